"""Element von Mises stresses of many recorded states on the device, for the reorientation test.

The reorientation batch records the object's nodes at four angles in every world (288 worlds of
the 312-node box: 1,152 states). The NumPy stress of `mjdefgrasp.elasticity.element_stress` (two SVDs
per element) ran on the host after the batch had ended: 8.9 s of a 76.4 s battery on an H100
host (by difference; README, Figures). This
kernel evaluates the same constitutive formulas, in float64 like the NumPy path, with one thread
per (state, element); tests/test_backend_warp_kernels.py checks it against `element_stress`.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from mjdefgrasp.elasticity.constitutive import ReferenceShape
from mjdefgrasp.material import ElasticModel, Material

_MODEL_CODE = {ElasticModel.COROTATIONAL: 0, ElasticModel.STVK: 1, ElasticModel.NEOHOOKEAN: 2}


@wp.func
def _polar_rotation64(f: wp.mat33d) -> wp.mat33d:
  """Proper rotation of F = R S (constitutive.polar_rotation): the smallest singular pair flipped
  when U Vᵀ would be a reflection."""
  u, s, v = wp.svd3(f)
  k = int(0)
  if s[1] < s[k]:
    k = 1
  if s[2] < s[k]:
    k = 2
  if wp.determinant(u) * wp.determinant(v) < wp.float64(0.0):
    for r in range(3):
      u[r, k] = -u[r, k]
  return u * wp.transpose(v)


@wp.func
def _cofactor64(f: wp.mat33d) -> wp.mat33d:
  """∂ det F / ∂F: columns c1 × c2, c2 × c0, c0 × c1."""
  c0 = wp.vec3d(f[0, 0], f[1, 0], f[2, 0])
  c1 = wp.vec3d(f[0, 1], f[1, 1], f[2, 1])
  c2 = wp.vec3d(f[0, 2], f[1, 2], f[2, 2])
  return wp.matrix_from_cols(wp.cross(c1, c2), wp.cross(c2, c0), wp.cross(c0, c1))


@wp.kernel
def _von_mises_kernel(
    nodes: wp.array2d(dtype=wp.vec3),
    tets: wp.array(dtype=wp.vec4i),
    dm_inv: wp.array(dtype=wp.mat33d),
    model: int,
    mu: wp.float64,
    lam: wp.float64,
    von_mises: wp.array2d(dtype=wp.float64),
):
  state, e = wp.tid()
  el = tets[e]
  x0 = wp.vec3d(nodes[state, el[0]])
  ds = wp.matrix_from_cols(
      wp.vec3d(nodes[state, el[1]]) - x0, wp.vec3d(nodes[state, el[2]]) - x0, wp.vec3d(nodes[state, el[3]]) - x0)
  f = ds * dm_inv[e]
  eye = wp.identity(3, dtype=wp.float64)
  p = wp.mat33d()
  if model == 0:
    r = _polar_rotation64(f)
    p = wp.float64(2.0) * mu * (f - r) + lam * (wp.trace(wp.transpose(r) * f) - wp.float64(3.0)) * r
  elif model == 1:
    strain = wp.float64(0.5) * (wp.transpose(f) * f - eye)
    p = f * (wp.float64(2.0) * mu * strain + lam * wp.trace(strain) * eye)
  else:
    lam_snh = lam + mu
    alpha = wp.float64(1.0) + mu / lam_snh
    p = mu * f + lam_snh * (wp.determinant(f) - alpha) * _cofactor64(f)
  j = wp.determinant(f)
  if not (j > wp.float64(0.0)):
    von_mises[state, e] = wp.float64(wp.nan)  # no physical Cauchy stress (constitutive.cauchy_stress)
    return
  sigma = p * wp.transpose(f) / j
  dev = sigma - wp.trace(sigma) / wp.float64(3.0) * eye
  von_mises[state, e] = wp.sqrt(wp.float64(1.5) * wp.ddot(dev, dev))


def element_von_mises(material: Material, shape: ReferenceShape, nodes: wp.array) -> np.ndarray:
  """Per-element von Mises stress [Pa] of every recorded state, shape nodes.shape[:-1] + (T,).

  nodes: node positions [m] on the device, vec3, shape (..., n) (any translation: the stress
  depends on edge vectors only); shape: the reference elements (constitutive.reference_shape).
  The same values as `element_stress(...).von_mises` to float64 rounding (NaN where det F ≤ 0);
  zero for a rigid material, as `stress_summary` reports.
  """
  lead, nvert = nodes.shape[:-1], nodes.shape[-1]
  ntet = len(shape.tets)
  if material.model is ElasticModel.RIGID:
    return np.zeros((*lead, ntet))
  nstate = int(np.prod(lead))
  out = wp.empty((nstate, ntet), dtype=wp.float64, device=nodes.device)
  if nstate:
    wp.launch(
        _von_mises_kernel,
        dim=(nstate, ntet),
        inputs=[
            nodes.reshape((nstate, nvert)),
            wp.array(shape.tets.astype(np.int32), dtype=wp.vec4i, device=nodes.device),
            wp.array(shape.dm_inv, dtype=wp.mat33d, device=nodes.device),
            _MODEL_CODE[material.model],
            material.lame_mu,
            material.lame_lambda,
        ],
        outputs=[out],
        device=nodes.device,
    )
  return out.numpy().reshape(*lead, ntet)
