"""Several Young's moduli of one object as worlds of one MuJoCo Warp batch, by dynamic similarity.

MuJoCo Warp keeps the flex's stiffness (the StVK force the co-rotational kernel subtracts, and the
K of the discrete integrator's M + hD + h²K solve) per model, not per world, so a batch holds one
modulus. But every elastic force of the object is linear in E at a fixed Poisson's ratio, and its
Rayleigh damping is β·K, so a world of the model at E_ref whose every mass and every other force is
multiplied by s = E_ref / E moves exactly as the model at E: M ẍ = f(x, ẋ) becomes
(s M) ẍ = s f(x, ẋ). What scales:

* masses and inertias (`body_mass`, `body_inertia`; gravity then scales with them, and gravity
  compensation is a share of the weight), joint armature;
* every force parameter: joint damping, stiffness and friction loss (and their polynomial terms),
  actuator gains, biases, damping, armature and force limits (so a motor's control stays in
  newtons of the unscaled world and its force scales);
* what MuJoCo derives from the masses (`mj_setConst`: subtree masses, the inverse weights that set
  each constraint's regularization, actuator acc0).

Constraint forces follow by themselves: MuJoCo's constraint model (positive solref: a time
constant and a damping ratio) asks for accelerations, and the forces that give them are
proportional to the mass. The constraint solver's stopping test is scale-free too (MuJoCo Warp
divides by each world's own trace of M). Sensed forces (the fingers' contact forces) are s times
the unscaled world's, and the backend divides them by s before any control law sees them.

Checked in float64 on MuJoCo C (the tests' box at 2e5 Pa scaled to 2e6 Pa against the model at
2e6 Pa, 300 steps of the fingers closing while the object settles: within 1e-10 m, where the
unscaled model and the model scaled without mj_setConst's quantities are over 1e-6 m off; `pytest
-s tests/test_warp_moduli.py -k scaled_model` prints the three) and in float32 on MuJoCo Warp
(the same file). Refused: anything the similarity does not
cover (a negative, i.e. absolute, solref; tendons; flex equality constraints, whose inverse
weights MuJoCo Warp keeps per model; flex edge springs).
"""

from __future__ import annotations

import copy
import dataclasses

import mujoco
import numpy as np
import warp as wp

from mjdefgrasp.errors import InputError

# Model fields multiplied by s (MuJoCo's names; MuJoCo Warp batches each over worlds).
SCALED_FIELDS = (
  "body_mass", "body_inertia", "dof_armature", "dof_damping", "dof_dampingpoly", "dof_frictionloss",
  "jnt_stiffness", "jnt_stiffnesspoly", "jnt_actfrcrange", "actuator_gainprm", "actuator_biasprm",
  "actuator_forcerange", "actuator_damping", "actuator_dampingpoly", "actuator_armature",
)
# What mj_setConst derives from them, taken from the scaled model (also batched in MuJoCo Warp).
DERIVED_FIELDS = ("body_subtreemass", "body_invweight0", "dof_invweight0", "actuator_acc0")
_SOLREFS = ("geom_solref", "jnt_solref", "dof_solref", "eq_solref", "flex_solref", "pair_solref", "pair_solreffriction")


def check_scalable(model: mujoco.MjModel) -> None:
  """Raises InputError where `model` has a part the mass-and-force scaling does not cover."""
  for name in _SOLREFS:
    values = np.asarray(getattr(model, name))
    if values.size and np.any(values[..., 0] < 0):
      raise InputError(f"moduli in one batch need time-constant solrefs; {name} has an absolute (negative) one")
  if model.ntendon:
    raise InputError("moduli in one batch do not cover tendons")
  if np.any(model.eq_type == mujoco.mjtEq.mjEQ_FLEX):
    raise InputError("moduli in one batch do not cover flex equality constraints")
  if np.any(model.flex_edgestiffness != 0) or np.any(model.flex_edgedamping != 0):
    raise InputError("moduli in one batch do not cover flex edge springs")


def scaled_model(model: mujoco.MjModel, scale: float) -> mujoco.MjModel:
  """A copy of `model` with every mass and force parameter times `scale` [-] (> 0) and the
  quantities mj_setConst derives from them recomputed: it moves as `model` does, with every force
  `scale` times as large."""
  if not scale > 0 or not np.isfinite(scale):
    raise InputError(f"a similarity scale must be a finite number > 0, got {scale}")
  check_scalable(model)
  out = copy.copy(model)
  for name in SCALED_FIELDS:
    getattr(out, name)[...] *= scale
  mujoco.mj_setConst(out, mujoco.MjData(out))
  return out


def scales(reference_young: float, young: np.ndarray) -> np.ndarray:
  """s = E_ref / E per world [-], shape (nworld,)."""
  young = np.asarray(young, dtype=np.float64)
  if not reference_young > 0 or not np.all(young > 0):
    raise InputError("Young's moduli must be > 0 Pa")
  return reference_young / young


def install(mjw_model, model: mujoco.MjModel, world_scale: np.ndarray) -> None:
  """Gives `mjw_model` (MuJoCo Warp's Model of `model`, one batch's) per-world copies of the
  scaled and derived fields: world w moves as `model` with its flex at E_ref / world_scale[w].

  world_scale: s per world [-], shape (nworld,). A batch whose scales are all 1 is left as it is.
  """
  world_scale = np.asarray(world_scale, dtype=np.float64)
  if np.all(world_scale == 1.0):
    return
  distinct, of_world = np.unique(world_scale, return_inverse=True)
  per_scale = [scaled_model(model, float(s)) for s in distinct]
  device = mjw_model.body_mass.device
  for name in SCALED_FIELDS + DERIVED_FIELDS:
    current = getattr(mjw_model, name)
    rows = np.stack([np.asarray(getattr(m, name), dtype=np.float64) for m in per_scale])[of_world]
    if rows.size == 0:
      continue
    setattr(mjw_model, name, wp.array(rows.astype(np.float32), dtype=current.dtype, device=device))


@wp.kernel
def _scale_rows_kernel(values: wp.array2d(dtype=float), factor: wp.array(dtype=float)):
  w, k = wp.tid()
  values[w, k] = values[w, k] * factor[w]


def unscale_forces(forces: wp.array, force_scale: wp.array | None) -> None:
  """forces[w, :] /= s_w in place: a scaled world's sensed forces in the unscaled world's newtons.

  forces: shape (nworld, k) [N]; force_scale: 1 / s per world, shape (nworld,) (None: no scaling)."""
  if force_scale is not None:
    wp.launch(_scale_rows_kernel, dim=forces.shape, inputs=[forces, force_scale])


@dataclasses.dataclass(frozen=True, eq=False)
class Members:
  """Which (object, E) unit each world of a batch belongs to.

  units: the units' prepared models (warp.WarpGraspModel), one object, one protocol; the batch runs
  `units[reference]`'s model with every other unit's worlds scaled (install). of_world: the unit of
  each world, shape (nworld,), int.
  """

  units: tuple
  of_world: np.ndarray
  reference: int = 0

  @classmethod
  def single(cls, wgm, nworld: int) -> Members:
    return cls(units=(wgm,), of_world=np.zeros(nworld, dtype=int))

  @classmethod
  def stacked(cls, units, counts, *, reference: int | None = None) -> Members:
    """units[k]'s worlds, counts[k] of them, one unit after another. reference: the unit whose
    model the batch runs (None: the one whose modulus is nearest the others' geometric mean, so
    the scales stay near 1)."""
    units = tuple(units)
    if reference is None:
      log_young = np.log([u.grasp.material.young for u in units])
      reference = int(np.argmin(np.abs(log_young - log_young.mean())))
    members = cls(units=units, of_world=np.repeat(np.arange(len(units)), counts), reference=reference)
    members.check()
    return members

  def check(self) -> None:
    """Raises InputError unless the units can share one batch (one object and protocol, one
    elastic model, Poisson's ratio, density, friction and damping; the same scene but for E)."""
    first = self.units[0].grasp
    for wgm in self.units[1:]:
      gm = wgm.grasp
      a, b = first.material, gm.material
      same_material = (a.model, a.poisson, a.density, a.friction, a.damping) == (b.model, b.poisson, b.density, b.friction, b.damping)
      if not same_material or gm.protocol != first.protocol or gm.reference is not first.reference and not (
        np.array_equal(gm.reference.nodes, first.reference.nodes) and np.array_equal(gm.reference.tets, first.reference.tets)
      ):
        raise InputError("only units of one object, protocol and material but for Young's modulus can share a batch")
      if wgm.model.nv != self.units[0].model.nv or float(wgm.model.opt.timestep) != float(self.units[0].model.opt.timestep):
        raise InputError("units sharing a batch must have the same scene but for Young's modulus")
      if wgm.model.opt.solver != self.units[0].model.opt.solver:
        raise InputError("units sharing a batch must run the same constraint solver (keep stiff moduli apart)")

  @property
  def reference_unit(self):
    return self.units[self.reference]

  @property
  def nworld(self) -> int:
    return len(self.of_world)

  @property
  def uniform(self) -> bool:
    return len(self.units) == 1 or bool(np.all(self.of_world == self.reference))

  def unit(self, w: int):
    return self.units[int(self.of_world[w])]

  def young(self) -> np.ndarray:
    """E per world [Pa], shape (nworld,)."""
    return np.array([u.grasp.material.young for u in self.units])[self.of_world]

  def scale(self) -> np.ndarray:
    """s = E_ref / E per world [-], shape (nworld,)."""
    return scales(self.reference_unit.grasp.material.young, self.young())

  def select(self, worlds: np.ndarray) -> Members:
    """The members of a batch made of these worlds (forks, resumed worlds, direction worlds)."""
    return dataclasses.replace(self, of_world=self.of_world[np.asarray(worlds, dtype=int)])

  def force_scale(self) -> wp.array | None:
    """1 / s per world on the current device (None when every world is the reference's)."""
    if self.uniform:
      return None
    return wp.array((1.0 / self.scale()).astype(np.float32), dtype=float)

  def install(self, mjw_model, model: mujoco.MjModel) -> None:
    """install() with these worlds' scales, `model` being the reference unit's (solver and test
    conditions applied)."""
    if not self.uniform:
      install(mjw_model, model, self.scale())
