"""The co-rotational correction on MuJoCo Warp: a Warp kernel behind `Model.callback.passive`.

MuJoCo Warp runs no C plugins, but calls `m.callback.passive(m, d)` at the end of its passive
stage (inside any captured step graph). The kernel there adds the same force as the C plugin,
f_corot − f_StVK per element (or f_corot alone when the flex has no native elasticity), with
one thread per (world, element) and atomic adds into `d.qfrc_passive`.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import warp as wp

from mjdefgrasp.elasticity import _plugin
from mjdefgrasp.errors import InputError
from mjdefgrasp.material import ElasticModel, Material


@dataclasses.dataclass(frozen=True, kw_only=True)
class CorotationalBinding:
  """A co-rotational plugin instance removed from a spec: what the Warp callback needs.

  Attributes:
    flex_name: the flex the instance acted on.
    young: Young's modulus E [Pa].
    poisson: Poisson's ratio ν [-].
  """

  flex_name: str
  young: float
  poisson: float

  def material(self) -> Material:
    return Material(model=ElasticModel.COROTATIONAL, young=self.young, poisson=self.poisson)


def strip_for_warp(spec: mujoco.MjSpec) -> list[CorotationalBinding]:
  """Deletes the co-rotational plugin instances from `spec`; returns them for the Warp callback.

  MuJoCo Warp ignores passive plugin instances (and refuses body plugins); stripping them keeps
  the compiled mjModel that feeds `put_model` free of the C plugin, so the correction is added
  exactly once, by `install_warp_passive`.
  """
  bindings = []
  for plugin in list(spec.plugins):
    if plugin.plugin_name != _plugin.PLUGIN_NAME:
      continue
    config = dict(plugin.config)
    try:
      bindings.append(CorotationalBinding(
          flex_name=config["flex"], young=float(config["young"]), poisson=float(config["poisson"])))
    except (KeyError, ValueError) as error:
      raise InputError(f"plugin instance {plugin.name!r} has an invalid config {config}") from error
    spec.delete(plugin)
  return bindings


@wp.func
def _polar_rotation(f: wp.mat33) -> wp.mat33:
  """Inversion-safe polar rotation: flip the smallest singular pair to make U, V proper."""
  u, s, v = wp.svd3(f)
  k = int(0)
  if s[1] < s[k]:
    k = 1
  if s[2] < s[k]:
    k = 2
  if wp.determinant(u) < 0.0:
    for r in range(3):
      u[r, k] = -u[r, k]
  if wp.determinant(v) < 0.0:
    for r in range(3):
      v[r, k] = -v[r, k]
  return u * wp.transpose(v)


@wp.kernel
def _corotational_kernel(
    flexvert_xpos: wp.array2d(dtype=wp.vec3),
    elem: wp.array(dtype=wp.vec4i),
    dm_inv: wp.array(dtype=wp.mat33),
    volume: wp.array(dtype=float),
    vert_dof: wp.array(dtype=wp.vec3i),
    vert_axis: wp.array(dtype=wp.mat33),
    mu: float,
    lam: float,
    subtract_native: int,
    qfrc_passive: wp.array2d(dtype=float),
):
  world, e = wp.tid()
  el = elem[e]
  x0 = flexvert_xpos[world, el[0]]
  ds = wp.matrix_from_cols(
      flexvert_xpos[world, el[1]] - x0, flexvert_xpos[world, el[2]] - x0, flexvert_xpos[world, el[3]] - x0)
  dmi = dm_inv[e]
  f = ds * dmi
  r = _polar_rotation(f)
  tr = wp.trace(wp.transpose(r) * f) - 3.0
  p = 2.0 * mu * (f - r) + lam * tr * r
  if subtract_native != 0:
    strain = 0.5 * (wp.transpose(f) * f - wp.identity(3, dtype=float))
    p = p - f * (2.0 * mu * strain + lam * wp.trace(strain) * wp.identity(3, dtype=float))
  h = -volume[e] * (p * wp.transpose(dmi))
  f1 = wp.vec3(h[0, 0], h[1, 0], h[2, 0])
  f2 = wp.vec3(h[0, 1], h[1, 1], h[2, 1])
  f3 = wp.vec3(h[0, 2], h[1, 2], h[2, 2])
  f0 = -(f1 + f2 + f3)
  for k in range(4):
    fk = f0
    if k == 1:
      fk = f1
    elif k == 2:
      fk = f2
    elif k == 3:
      fk = f3
    dof = vert_dof[el[k]]
    axis = vert_axis[el[k]]  # rows: world axes of the vertex's slide joints
    for a in range(3):
      if dof[a] >= 0:
        wp.atomic_add(qfrc_passive, world, dof[a], wp.dot(wp.vec3(axis[a, 0], axis[a, 1], axis[a, 2]), fk))


def _vertex_slide_dofs(mj_model: mujoco.MjModel, flex: int) -> tuple[np.ndarray, np.ndarray]:
  """Per flex vertex: up to 3 slide dofs and their world axes (the chain must be slides only)."""
  data = mujoco.MjData(mj_model)
  mujoco.mj_kinematics(mj_model, data)
  adr, num = mj_model.flex_vertadr[flex], mj_model.flex_vertnum[flex]
  dofs = np.full((num, 3), -1, dtype=np.int32)
  axes = np.zeros((num, 3, 3), dtype=np.float32)
  for v in range(num):
    joints = []
    b = mj_model.flex_vertbodyid[adr + v]
    while b > 0:
      joints.extend(range(mj_model.body_jntadr[b], mj_model.body_jntadr[b] + mj_model.body_jntnum[b]))
      b = mj_model.body_parentid[b]
    if len(joints) > 3 or any(mj_model.jnt_type[j] != mujoco.mjtJoint.mjJNT_SLIDE for j in joints):
      raise InputError("the Warp co-rotational callback supports flex vertices on up to 3 slide joints only")
    for a, j in enumerate(joints):
      dofs[v, a] = mj_model.jnt_dofadr[j]
      axes[v, a] = data.xaxis[j]
  return dofs, axes


def _flex_id(mj_model: mujoco.MjModel, flex_name: str) -> int:
  flex = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_FLEX, flex_name)
  if flex < 0:
    raise InputError(f"the model has no flex named {flex_name!r}")
  if mj_model.flex_dim[flex] != 3 or mj_model.flex_interp[flex] != 0:
    raise InputError(f"flex {flex_name!r} must be 3D with per-vertex dofs for the co-rotational model")
  return flex


def _has_native_elasticity(mj_model: mujoco.MjModel, flex: int) -> bool:
  start = mj_model.flex_stiffnessadr[flex]
  if start < 0:
    return False
  later = [a for a in mj_model.flex_stiffnessadr[flex + 1:] if a >= 0]
  stop = later[0] if later else mj_model.nflexstiffness
  return bool(np.any(mj_model.flex_stiffness[start:stop] != 0))


def install_warp_passive(mjw_model, mj_model: mujoco.MjModel, material: Material, *, flex_name: str) -> None:
  """Installs the co-rotational correction as (part of) `mjw_model.callback.passive`.

  `mj_model` must be the stripped model that `mjw_model` was made from. A callback already
  installed is kept and called first. No-op for materials other than co-rotational.
  """
  if material.model is not ElasticModel.COROTATIONAL:
    return
  flex = _flex_id(mj_model, flex_name)
  adr = mj_model.flex_vertadr[flex]
  eadr, nelem = mj_model.flex_elemdataadr[flex], mj_model.flex_elemnum[flex]
  elem_local = mj_model.flex_elem[eadr : eadr + 4 * nelem].reshape(-1, 4)
  ref = mj_model.flex_vert0[adr : adr + mj_model.flex_vertnum[flex]] * 2.0 * mj_model.flex_size[flex]
  x = ref[elem_local]
  dm = np.swapaxes(x[:, 1:] - x[:, :1], -1, -2)
  det = np.linalg.det(dm)
  if not np.all(np.abs(det) > 0):
    raise InputError(f"flex {flex_name!r} has a degenerate element in its reference configuration")
  dofs, axes = _vertex_slide_dofs(mj_model, flex)

  device = mjw_model.flex_elem.device
  arrays = dict(
      elem=wp.array((elem_local + adr).astype(np.int32), dtype=wp.vec4i, device=device),
      dm_inv=wp.array(np.linalg.inv(dm).astype(np.float32), dtype=wp.mat33, device=device),
      volume=wp.array((np.abs(det) / 6.0).astype(np.float32), dtype=float, device=device),
      vert_dof=wp.array(np.pad(dofs, ((adr, 0), (0, 0)), constant_values=-1), dtype=wp.vec3i, device=device),
      vert_axis=wp.array(np.pad(axes, ((adr, 0), (0, 0), (0, 0))), dtype=wp.mat33, device=device),
  )
  mu, lam = float(material.lame_mu), float(material.lame_lambda)
  subtract = int(_has_native_elasticity(mj_model, flex))
  previous = mjw_model.callback.passive

  def passive(m, d):
    if previous is not None:
      previous(m, d)
    wp.launch(
        _corotational_kernel,
        dim=(d.nworld, nelem),
        inputs=[d.flexvert_xpos, arrays["elem"], arrays["dm_inv"], arrays["volume"], arrays["vert_dof"],
                arrays["vert_axis"], mu, lam, subtract],
        outputs=[d.qfrc_passive],
    )

  passive.corotational_arrays = arrays  # keeps the buffers alive with the callback
  mjw_model.callback.passive = passive
