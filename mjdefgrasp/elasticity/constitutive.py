"""Constitutive models of the tetrahedral elements in NumPy (float64), for metrics and tests.

Everything is vectorized over elements and an optional leading world axis: positions have shape
(n, 3) or (nworld, n, 3) and results carry the same leading axes. The reference configuration is a
`TetMesh`; the deformation gradient of element e is F = Ds Dm⁻¹ with Ds, Dm the edge matrices
[x1 − x0, x2 − x0, x3 − x0] of the current and reference element.

Energy densities ψ(F) [J/m³] with Lamé parameters μ, λ from Young's modulus and Poisson's ratio:
  corotational: μ‖F − R‖² + ½λ tr(RᵀF − I)², R the inversion-safe polar rotation of F;
  stvk: μ tr(E²) + ½λ tr(E)², E = ½(FᵀF − I) (MuJoCo's native 3D flex elasticity);
  neohookean: simplified stable Neo-Hookean (Smith et al. 2018, without the log barrier),
    ½μ(I_C − 3) + ½λ'(J − α)² − ½λ'(1 − α)², λ' = λ + μ, α = 1 + μ/λ', which has the same
    small-strain limit as the others. MuJoCo's own experimental SNH (mjsFlex.elastic3d = 1) is
    an edge-metric formulation whose exact energy is not documented, so this is a stand-in for
    metrics, not a reproduction of MuJoCo's SNH forces.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mjdefgrasp.errors import InputError
from mjdefgrasp.material import ElasticModel, Material
from mjdefgrasp.tetra.tetmesh import TetMesh

_IDENTITY = np.eye(3)


@dataclasses.dataclass(frozen=True, kw_only=True)
class ReferenceShape:
  """Per-element reference data.

  Attributes:
    tets: element node ids, shape (T, 4).
    dm_inv: inverse reference edge matrices Dm⁻¹ [1/m], shape (T, 3, 3).
    volume: reference volumes |det Dm| / 6 [m³], shape (T,), > 0.
  """

  tets: np.ndarray
  dm_inv: np.ndarray
  volume: np.ndarray


@dataclasses.dataclass(frozen=True, kw_only=True)
class StressState:
  """Stress and energy of every element (leading axes as the positions', e.g. (nworld,)).

  Attributes:
    deformation_gradient: F [-], shape (..., T, 3, 3).
    first_piola: first Piola-Kirchhoff stress P = ∂ψ/∂F [Pa], shape (..., T, 3, 3).
    cauchy: Cauchy stress σ = P Fᵀ / det F [Pa], shape (..., T, 3, 3); NaN where det F ≤ 0.
    von_mises: von Mises stress of σ [Pa], shape (..., T).
    energy_density: ψ [J/m³], shape (..., T).
    element_energy: V ψ [J], shape (..., T).
    strain_energy: total elastic energy Σ V ψ [J], shape (...).
  """

  deformation_gradient: np.ndarray
  first_piola: np.ndarray
  cauchy: np.ndarray
  von_mises: np.ndarray
  energy_density: np.ndarray
  element_energy: np.ndarray
  strain_energy: np.ndarray


def reference_shape(reference: TetMesh) -> ReferenceShape:
  """Dm⁻¹ and volumes of the reference mesh; raises InputError on a degenerate element."""
  x = reference.nodes[reference.tets]
  dm = np.swapaxes(x[:, 1:] - x[:, :1], -1, -2)  # columns are edges
  det = np.linalg.det(dm)
  # F = Ds Dm⁻¹ does not depend on vertex order, so negatively oriented elements (as MuJoCo's
  # flexcomp grids produce) are fine; only flat ones are not.
  if not np.all(np.abs(det) > 0):
    bad = int(np.argmin(np.abs(det)))
    raise InputError(f"reference element {bad} is degenerate (det Dm = {det[bad]:.3g})")
  return ReferenceShape(tets=reference.tets, dm_inv=np.linalg.inv(dm), volume=np.abs(det) / 6.0)


def deformation_gradient(shape: ReferenceShape, positions: np.ndarray) -> np.ndarray:
  """F = Ds Dm⁻¹ [-], shape (..., T, 3, 3), from node positions (..., n, 3) [m]."""
  x = np.asarray(positions, dtype=np.float64)[..., shape.tets, :]  # (..., T, 4, 3)
  ds = np.swapaxes(x[..., 1:, :] - x[..., :1, :], -1, -2)
  return ds @ shape.dm_inv


def polar_rotation(f: np.ndarray) -> np.ndarray:
  """Proper rotation R of F = R S, inversion safe (the argmax of tr(RᵀF) over SO(3))."""
  u, _, vt = np.linalg.svd(f)
  # NumPy sorts singular values descending: flipping the last columns flips the smallest one.
  sign = np.sign(np.linalg.det(u @ vt))
  sign = np.where(sign == 0, 1.0, sign)
  u = u.copy()
  u[..., :, 2] *= sign[..., None]
  return u @ vt


def _lame(material: Material) -> tuple[float, float]:
  return material.lame_mu, material.lame_lambda


def _green_strain(f: np.ndarray) -> np.ndarray:
  return 0.5 * (np.swapaxes(f, -1, -2) @ f - _IDENTITY)


def _trace(a: np.ndarray) -> np.ndarray:
  return np.trace(a, axis1=-2, axis2=-1)


def _snh_constants(mu: float, lam: float) -> tuple[float, float]:
  lam_snh = lam + mu
  return lam_snh, 1.0 + mu / lam_snh


def _cofactor(f: np.ndarray) -> np.ndarray:
  """∂ det F / ∂F."""
  c0, c1, c2 = f[..., :, 0], f[..., :, 1], f[..., :, 2]
  return np.stack([np.cross(c1, c2), np.cross(c2, c0), np.cross(c0, c1)], axis=-1)


def energy_density(model: ElasticModel, f: np.ndarray, mu: float, lam: float) -> np.ndarray:
  """ψ(F) [J/m³], shape F.shape[:-2]."""
  model = ElasticModel.parse(model)
  if model is ElasticModel.COROTATIONAL:
    r = polar_rotation(f)
    return mu * np.sum((f - r) ** 2, axis=(-2, -1)) + 0.5 * lam * (_trace(np.swapaxes(r, -1, -2) @ f) - 3.0) ** 2
  if model is ElasticModel.STVK:
    e = _green_strain(f)
    return mu * np.sum(e * e, axis=(-2, -1)) + 0.5 * lam * _trace(e) ** 2
  if model is ElasticModel.NEOHOOKEAN:
    lam_snh, alpha = _snh_constants(mu, lam)
    j = np.linalg.det(f)
    return 0.5 * mu * (np.sum(f * f, axis=(-2, -1)) - 3.0) + 0.5 * lam_snh * ((j - alpha) ** 2 - (1.0 - alpha) ** 2)
  raise InputError(f"material model {model.value!r} has no elastic energy")


def first_piola(model: ElasticModel, f: np.ndarray, mu: float, lam: float) -> np.ndarray:
  """P = ∂ψ/∂F [Pa], shape F.shape."""
  model = ElasticModel.parse(model)
  if model is ElasticModel.COROTATIONAL:
    r = polar_rotation(f)
    tr = _trace(np.swapaxes(r, -1, -2) @ f) - 3.0
    return 2.0 * mu * (f - r) + lam * tr[..., None, None] * r
  if model is ElasticModel.STVK:
    e = _green_strain(f)
    return f @ (2.0 * mu * e + lam * _trace(e)[..., None, None] * _IDENTITY)
  if model is ElasticModel.NEOHOOKEAN:
    lam_snh, alpha = _snh_constants(mu, lam)
    j = np.linalg.det(f)
    return mu * f + lam_snh * (j - alpha)[..., None, None] * _cofactor(f)
  raise InputError(f"material model {model.value!r} has no elastic stress")


def cauchy_stress(p: np.ndarray, f: np.ndarray) -> np.ndarray:
  """σ = P Fᵀ / det F [Pa]; NaN for inverted or collapsed elements (no physical Cauchy stress)."""
  j = np.linalg.det(f)
  with np.errstate(divide="ignore", invalid="ignore"):
    sigma = (p @ np.swapaxes(f, -1, -2)) / j[..., None, None]
  return np.where((j > 0)[..., None, None], sigma, np.nan)


def von_mises(sigma: np.ndarray) -> np.ndarray:
  """√(3/2 s:s) with s the deviatoric part of σ [Pa]."""
  dev = sigma - _trace(sigma)[..., None, None] / 3.0 * _IDENTITY
  return np.sqrt(1.5 * np.sum(dev * dev, axis=(-2, -1)))


def _model_of(material: Material) -> ElasticModel:
  if material.model is ElasticModel.RIGID:
    raise InputError("a rigid material has no elastic stress or energy")
  return material.model


def element_stress(material: Material, reference: TetMesh | ReferenceShape, positions: np.ndarray) -> StressState:
  """Stress and strain energy of every element for node positions (..., n, 3) [m]."""
  shape = reference if isinstance(reference, ReferenceShape) else reference_shape(reference)
  model = _model_of(material)
  mu, lam = _lame(material)
  f = deformation_gradient(shape, positions)
  p = first_piola(model, f, mu, lam)
  sigma = cauchy_stress(p, f)
  psi = energy_density(model, f, mu, lam)
  element_energy = psi * shape.volume
  return StressState(
      deformation_gradient=f,
      first_piola=p,
      cauchy=sigma,
      von_mises=von_mises(sigma),
      energy_density=psi,
      element_energy=element_energy,
      strain_energy=element_energy.sum(axis=-1),
  )


def strain_energy(material: Material, reference: TetMesh | ReferenceShape, positions: np.ndarray) -> np.ndarray:
  """U = Σ V ψ [J], shape positions.shape[:-2]."""
  shape = reference if isinstance(reference, ReferenceShape) else reference_shape(reference)
  mu, lam = _lame(material)
  f = deformation_gradient(shape, positions)
  return (energy_density(_model_of(material), f, mu, lam) * shape.volume).sum(axis=-1)


def nodal_forces(material: Material, reference: TetMesh | ReferenceShape, positions: np.ndarray) -> np.ndarray:
  """Elastic forces −∂U/∂x [N] on every node, shape positions.shape."""
  shape = reference if isinstance(reference, ReferenceShape) else reference_shape(reference)
  positions = np.asarray(positions, dtype=np.float64)
  mu, lam = _lame(material)
  f = deformation_gradient(shape, positions)
  p = first_piola(_model_of(material), f, mu, lam)
  # ∂U/∂Ds = V P Dm⁻ᵀ: its columns are the gradients on nodes 1..3; node 0 balances them.
  h = -shape.volume[..., None, None] * (p @ np.swapaxes(shape.dm_inv, -1, -2))
  g = np.swapaxes(h, -1, -2)  # (..., T, 3 nodes, 3 xyz)
  per_node = np.concatenate([-g.sum(axis=-2, keepdims=True), g], axis=-2)  # (..., T, 4, 3)
  out = np.zeros(positions.shape)
  lead = positions.shape[:-2]
  flat_out = out.reshape(-1, *positions.shape[-2:])
  flat_in = per_node.reshape(-1, *per_node.shape[-3:])
  for w in range(flat_out.shape[0]):
    np.add.at(flat_out[w], shape.tets.ravel(), flat_in[w].reshape(-1, 3))
  return flat_out.reshape(*lead, *positions.shape[-2:])
