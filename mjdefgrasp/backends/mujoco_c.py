"""MuJoCo C backend: squeeze and pickup of one grasp on one CPU thread (grasps run in parallel processes).

A ``GraspModel`` is the static part (compiled model with the hand attached, ids, settled object
state, target force); every grasp starts from the settled state with the hand moved to its pose,
so grasps are independent and results do not depend on how they are spread over processes.
"""

from __future__ import annotations

import dataclasses
import math
import time as wallclock
from collections.abc import Callable

import mujoco
import numpy as np

from mjdefgrasp.dataset.schema import GraspStatus
from mjdefgrasp.errors import InputError
from mjdefgrasp.hand import control, sensing
from mjdefgrasp.hand.attach import HandIds, attach_hand
from mjdefgrasp.hand.geometry import FRANKA
from mjdefgrasp.hand.target import hold
from mjdefgrasp.hand.trajectory import angular_jerk_ramp, discrete_target, linear_jerk_ramp, rotate_about_axis, spin_profile
from mjdefgrasp.material import ElasticModel, Material
from mjdefgrasp.metrics.deformation import max_deformation, spread
from mjdefgrasp.metrics.features import GraspFeatures, grasp_features
from mjdefgrasp.metrics.stress import stress_summary
from mjdefgrasp.protocol import settle as settle_law
from mjdefgrasp.protocol import squeeze as squeeze_law
from mjdefgrasp.protocol.config import PickupSuccessRule, ProtocolConfig, SettleConfig, SqueezeConfig
from mjdefgrasp.protocol.directions import DIRECTIONS
from mjdefgrasp.protocol.dynamic import DynamicConfig, DynamicTest, failure_acceleration, slip_force
from mjdefgrasp.scene.build import FLEX_NAME, Scene
from mjdefgrasp.scene.load import load_spec
from mjdefgrasp.tetra.tetmesh import TetMesh

# Where the hand waits while the object settles: far above the platform, out of every contact.
_PARKED_POSE = np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0])
_STATE = mujoco.mjtState.mjSTATE_INTEGRATION
# Squeeze and pickup check divergence every this many steps (a NaN propagates; a few ms of delay is
# harmless); a dynamic-test direction checks every step, since it can end between two such checks.
_CHECK_EVERY = 10
# MuJoCo's warnings for a position, velocity or acceleration beyond mjMAXVAL or not finite.
_BAD_STATE_WARNINGS = {
  mujoco.mjtWarning.mjWARN_BADQPOS: "position (qpos",
  mujoco.mjtWarning.mjWARN_BADQVEL: "velocity (qvel",
  mujoco.mjtWarning.mjWARN_BADQACC: "acceleration (qacc",
}


@dataclasses.dataclass(frozen=True, kw_only=True)
class GraspModel:
  """Static per-(object, material) simulation data.

  model: compiled scene with the hand; hand: its ids; material, reference: the object's material
  and tetrahedral mesh in the mesh frame; offset: mesh → world [m], shape (3,); mass [kg];
  target_force: F_p [N]; settled_state: mj_getState (INTEGRATION) after settling;
  pre_contact_positions: settled node positions, world [m], shape (n, 3); settle: how the object
  moved on the platform while it settled (tools/settle_motion.py prints it); node_mass: the flex's
  lumped vertex masses [kg], shape (n,) (`scene.load.lump_node_masses`; empty for a rigid object).
  """

  model: mujoco.MjModel
  hand: HandIds
  flex_id: int
  object_geoms: np.ndarray | None
  object_body: int
  platform_actuator: int
  platform_geom: int
  material: Material
  reference: TetMesh
  offset: np.ndarray
  mass: float
  target_force: float
  settled_state: np.ndarray
  pre_contact_positions: np.ndarray
  protocol: ProtocolConfig
  settle: settle_law.SettleMotion
  node_mass: np.ndarray


def prepare(scene: Scene, protocol: ProtocolConfig) -> GraspModel:
  """Compiles the scene with the hand parked and lets the object settle on the platform."""
  spec = load_spec(scene)
  handles = attach_hand(spec, pose_world=_PARKED_POSE, prefix="hand/")
  model = spec.compile()
  # MuJoCo's autoreset would restart a diverged run from qpos0 and step on as if nothing had
  # happened (a grasp of the unsettled object, or a reorientation from the initial pose); with it
  # off the bad state stays, and the checks below fail the grasp with the reason.
  model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET
  ids = handles.ids(model)
  _check_finger_force_cap(model, ids, protocol.squeeze)
  rigid = scene.material.model is ElasticModel.RIGID
  object_body = model.body("object").id if rigid else -1
  object_geoms = np.flatnonzero(model.geom_bodyid == object_body) if rigid else None
  data = mujoco.MjData(model)
  data.ctrl[ids.finger_actuators] = 0.0
  mujoco.mj_forward(model, data)
  settle = _settle(model, data, scene, protocol.settle, rigid_body=object_body)
  refusal = settle_law.refusal(settle, protocol.settle)
  if refusal is not None:
    raise InputError(f"{scene.object.name} at E = {scene.material.young:g} Pa {refusal}")
  state = np.empty(mujoco.mj_stateSize(model, _STATE))
  mujoco.mj_getState(model, data, state, _STATE)
  gravity = float(np.linalg.norm(model.opt.gravity))
  gm = GraspModel(
    model=model,
    hand=ids,
    flex_id=-1 if rigid else mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_FLEX, FLEX_NAME),
    object_geoms=object_geoms,
    object_body=object_body,
    platform_actuator=model.actuator("platform_lift").id,
    platform_geom=model.geom("platform").id,
    material=scene.material,
    reference=scene.object.tet,
    offset=np.asarray(scene.offset, dtype=np.float64),
    mass=scene.mass,
    target_force=protocol.squeeze.target_force(
      mass=scene.mass, friction=scene.material.friction, young=scene.material.young, gravity=gravity
    ),
    settled_state=state,
    pre_contact_positions=np.zeros(0),
    protocol=protocol,
    settle=settle,
    node_mass=np.zeros(0) if rigid else model.body_mass[model.flex_vertbodyid].copy(),
  )
  return dataclasses.replace(gm, pre_contact_positions=node_positions(gm, data))


def _check_finger_force_cap(model: mujoco.MjModel, ids: HandIds, squeeze: SqueezeConfig) -> None:
  """The controllers clip each finger's command at squeeze.max_finger_force [N]; MuJoCo clamps it
  at the motor's ctrlrange, so a cap above that range would be silently lower than asked."""
  motor_range = float(model.actuator_ctrlrange[ids.finger_actuators, 1].min())
  if squeeze.max_finger_force > motor_range:  # > 0 is SqueezeConfig's own check
    raise InputError(f"squeeze.max_finger_force must be in (0, {motor_range:g}] N (the hand's finger motor range), "
                     f"got {squeeze.max_finger_force:g} N")


def _settle(model: mujoco.MjModel, data: mujoco.MjData, scene: Scene, config: SettleConfig, *, rigid_body: int) -> settle_law.SettleMotion:
  """Steps the object onto the platform for config.time [s], then on until its nodes are slower
  than config.max_speed or config.max_time has passed; returns how it moved meanwhile."""

  def nodes() -> np.ndarray:
    return _object_nodes(data, rigid_body=rigid_body, reference=scene.object.tet.nodes)

  steps = int(round(config.time / model.opt.timestep))
  max_steps = max(steps, int(round(config.max_time / model.opt.timestep)))
  return step_measuring_motion(model, data, steps, placed=nodes(), nodes=nodes, until_speed=config.max_speed,
                               max_steps=max_steps)


def step_measuring_motion(
  model: mujoco.MjModel, data: mujoco.MjData, steps: int, *, placed: np.ndarray, nodes: Callable[[], np.ndarray],
  until_speed: float = math.inf, max_steps: int = 0,
) -> settle_law.SettleMotion:
  """Steps `steps` times with no control, then on while the last step's largest node speed is
  above `until_speed` [m/s], `max_steps` steps in all at most; returns the object's motion from
  `placed` (node positions, world [m], shape (n, 3)) to where `nodes()` then puts them, and their
  last speed."""
  current = nodes()
  speed = 0.0
  taken = 0
  while taken < steps or (taken < max_steps and speed > until_speed):
    previous = current
    mujoco.mj_step(model, data)
    current = nodes()
    speed = settle_law.node_speed(previous, current, model.opt.timestep)
    taken += 1
  return settle_law.settle_motion(placed, current, time=data.time, speed=speed)


def object_com(gm: GraspModel, data: mujoco.MjData) -> np.ndarray:
  """Object centre of mass, world [m], shape (3,)."""
  if gm.object_geoms is None:
    return centre_of_mass(gm, data.flexvert_xpos)
  return data.xipos[gm.object_body].copy()


def centre_of_mass(gm: GraspModel, nodes: np.ndarray) -> np.ndarray:
  """Mass-weighted mean of flex node positions [m], shape (..., n, 3) → (..., 3)."""
  return np.einsum("n,...ni->...i", gm.node_mass, nodes) / gm.node_mass.sum()


def node_positions(gm: GraspModel, data: mujoco.MjData) -> np.ndarray:
  """Object node positions, world [m], shape (n, 3); a rigid object carries its mesh nodes along."""
  return _object_nodes(data, rigid_body=gm.object_body, reference=gm.reference.nodes)


def _object_nodes(data: mujoco.MjData, *, rigid_body: int, reference: np.ndarray) -> np.ndarray:
  """The flex's vertices, or the reference nodes [m] (n, 3) carried by rigid_body (>= 0)."""
  if rigid_body < 0:
    return data.flexvert_xpos.copy()
  rotation = data.xmat[rigid_body].reshape(3, 3)
  return reference @ rotation.T + data.xpos[rigid_body]


@dataclasses.dataclass(kw_only=True)
class PickupResult:
  """One grasp's outcome; arrays are NaN where the stage was not reached."""

  status: GraspStatus
  failure_reason: str = ""
  pickup_success: float = np.nan
  stress_max: float = np.nan
  deformation_max: float = np.nan
  strain_energy: float = np.nan
  features: dict[str, float] = dataclasses.field(default_factory=dict)
  per_finger: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
  pickup_slip: float = np.nan
  squeeze_time: float = np.nan
  sim_time: float = 0.0
  wall_time: float = 0.0
  solver_warnings: int = 0
  gripper_distance_at_force: float = np.nan
  gripper_force_at_force: float = np.nan
  arrays: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)


class _Diverged(Exception):
  def __init__(self, reason: str):
    super().__init__(reason)
    self.reason = reason


class GraspRun:
  """Stepping helpers for one grasp on one MjData (the controllers are pure functions elsewhere)."""

  def __init__(self, gm: GraspModel, pose_world: np.ndarray):
    self.gm = gm
    self.model = gm.model
    self.data = mujoco.MjData(gm.model)
    mujoco.mj_setState(self.model, self.data, gm.settled_state, _STATE)
    ids = gm.hand
    self.data.qpos[ids.free_qpos : ids.free_qpos + 7] = pose_world
    self.data.qvel[ids.free_dof : ids.free_dof + 6] = 0.0
    self.data.qpos[ids.finger_qpos] = FRANKA.max_travel  # fully open
    self.data.qvel[ids.finger_dofs] = 0.0
    self.data.time = 0.0
    self.pose = np.asarray(pose_world, dtype=np.float64)
    self.hold_target = hold(self.pose[None])
    self.gains = control.HandGains.for_timestep(self.model.opt.timestep)
    self.squeeze = squeeze_law.initial_state(1)
    self.target_force = gm.target_force
    self.platform_target = 0.0
    self.steps = 0
    self.saturated_steps = 0
    mujoco.mj_forward(self.model, self.data)

  # -- forking ------------------------------------------------------------------------------
  def snapshot(self) -> tuple:
    """Everything needed to continue this run elsewhere: simulator state and controller state."""
    state = np.empty(mujoco.mj_stateSize(self.model, _STATE))
    mujoco.mj_getState(self.model, self.data, state, _STATE)
    return state, self.pose.copy(), self.squeeze, self.target_force, self.platform_target, self.steps

  @classmethod
  def resume(cls, gm: GraspModel, snapshot: tuple) -> GraspRun:
    state, pose, squeeze, target_force, platform_target, steps = snapshot
    run = cls.__new__(cls)
    run.gm, run.model = gm, gm.model
    run.data = mujoco.MjData(gm.model)
    mujoco.mj_setState(run.model, run.data, state, _STATE)
    run.pose = pose.copy()
    run.hold_target = hold(run.pose[None])
    run.gains = control.HandGains.for_timestep(run.model.opt.timestep)
    run.squeeze, run.target_force, run.platform_target, run.steps = squeeze, target_force, platform_target, steps
    run.saturated_steps = 0
    mujoco.mj_forward(run.model, run.data)
    return run

  def fork(self) -> Fork:
    data, ids = self.data, self.gm.hand
    rotation = data.xmat[ids.hand_body].reshape(3, 3)
    pads = data.site_xpos[ids.pad_sites]
    tips = pads + (FRANKA.distal_edge_z - FRANKA.pad_centre_z) * rotation[:, 2][None]
    state = np.empty(mujoco.mj_stateSize(self.model, _STATE))
    mujoco.mj_getState(self.model, data, state, _STATE)
    return Fork(
      state=state,
      hand_pose=self.pose.copy(),
      object_com=object_com(self.gm, data),
      fingertip_midpoint=tips.mean(axis=0),
      finger_positions=data.qpos[ids.finger_qpos].copy(),
    )

  # -- measurements -------------------------------------------------------------------------
  def contacts(self) -> sensing.FingerContacts:
    return _contacts(self.gm, self.model, self.data)

  def object_on_platform(self) -> bool:
    contact = self.data.contact
    ncon = self.data.ncon
    if ncon == 0:
      return False
    geoms = contact.geom[:ncon]
    return bool(np.any(geoms == self.gm.platform_geom))

  def hand_touches_object(self) -> bool:
    return bool(np.any(self.contacts().count > 0))

  def surface_separation(self, contacts: sensing.FingerContacts) -> float:
    """Pad-to-surface finger separation [m] of the last step, whose `contacts` these are."""
    ids = self.gm.hand
    return float(squeeze_law.surface_separation(
      finger_position=self.data.qpos[ids.finger_qpos], finger_velocity=self.data.qvel[ids.finger_dofs],
      finger_depth=contacts.depth, timestep=self.model.opt.timestep,
    ))

  # -- stepping -----------------------------------------------------------------------------
  def step(self, contacts: sensing.FingerContacts) -> None:
    gm, data = self.gm, self.data
    ids = gm.hand
    ctrl, self.squeeze = squeeze_law.squeeze_step(
      self.squeeze,
      time=data.time,
      timestep=self.model.opt.timestep,
      finger_position=data.qpos[ids.finger_qpos][None],
      finger_velocity=data.qvel[ids.finger_dofs][None],
      finger_force=contacts.normal_force[None],
      in_contact=contacts.in_contact[None],
      finger_depth=contacts.depth[None],
      target_force=np.array([self.target_force]),
      config=gm.protocol.squeeze,
    )
    data.ctrl[ids.finger_actuators] = ctrl[0]
    data.ctrl[gm.platform_actuator] = self.platform_target
    control.apply_hand_control(self.model, data, ids, self.hold_target, self.gains)
    mujoco.mj_step(self.model, data)
    self.steps += 1
    self.saturated_steps += at_iteration_cap(self.model, data)
    if self.steps % _CHECK_EVERY == 0:
      self.check_divergence()

  def check_divergence(self) -> None:
    data, limits = self.data, self.gm.protocol.divergence
    check_state(data)
    if self.gm.object_geoms is None:
      speed = np.abs(data.qvel).max() if data.qvel.size else 0.0
      if speed > limits.max_node_speed:
        raise _Diverged(f"runaway: a degree of freedom moves at {speed:.3g} m/s")
      distance = np.linalg.norm(data.flexvert_xpos - self.pose[:3], axis=1).max()
      if distance > limits.max_node_distance:
        raise _Diverged(f"runaway: object nodes {distance:.3g} m from the hand")


def at_iteration_cap(model: mujoco.MjModel, data: mujoco.MjData) -> bool:
  """Whether the last step's constraint solve stopped at the iteration cap (opt.iterations) in
  any island: the count MuJoCo Warp's batches keep per world (the solver_warnings column)."""
  return bool(data.solver_niter[: max(int(data.nisland), 1)].max() >= model.opt.iterations)


def check_state(data: mujoco.MjData) -> None:
  """Raises _Diverged if the state is not finite or MuJoCo flagged a bad position, velocity or
  acceleration (prepare turns MuJoCo's autoreset off, so such a state stays to be seen)."""
  for warning, kind in _BAD_STATE_WARNINGS.items():
    if data.warning[warning].number:
      raise _Diverged(f"MuJoCo flagged a bad {kind}[{data.warning[warning].lastinfo}])")
  if not (np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))):
    raise _Diverged("non-finite state (NaN or inf)")


def torn_apart(gm: GraspModel, data: mujoco.MjData, limit: float) -> str:
  """Why the flex object counts as torn apart (its nodes spread beyond limit [m] from their
  centroid: DivergenceConfig.max_spread times the rest spread), or "" (a rigid object cannot tear;
  a non-finite spread is check_state's to name)."""
  if gm.object_geoms is not None:
    return ""
  size = float(spread(data.flexvert_xpos))
  if not size > limit:
    return ""
  return f"runaway: the object spread to {size / (limit / gm.protocol.divergence.max_spread):.3g} times its rest size"


@dataclasses.dataclass(frozen=True, kw_only=True)
class Fork:
  """A grasp's state right after pickup, from which each direction of a dynamic test starts.

  state: mj_getState (INTEGRATION: positions, velocities, controls, warm start, equality flags).
  hand_pose: the hand's commanded pose then [m, quaternion], shape (7,).
  object_com: object centre of mass then, world [m], shape (3,).
  fingertip_midpoint: midpoint between the fingertips (distal pad edges), world [m], shape (3,).
  finger_positions: finger joint positions to freeze at [m], shape (2,).
  """

  state: np.ndarray
  hand_pose: np.ndarray
  object_com: np.ndarray
  fingertip_midpoint: np.ndarray
  finger_positions: np.ndarray


def run_pickup(gm: GraspModel, pose_mesh: np.ndarray) -> PickupResult:
  """The pickup test alone (see run_grasp)."""
  return run_grasp(gm, pose_mesh, pickup=True)[0]


def run_grasp(
  gm: GraspModel,
  pose_mesh: np.ndarray,
  *,
  pickup: bool = True,
  acceleration_fork: bool = False,
  reorient_fork: bool = False,
  dynamic: DynamicConfig = DynamicConfig(),
) -> tuple[PickupResult, Fork | None, Fork | None]:
  """Squeeze to F_p, measure the features, lower the platform, hold; all bounded in simulated time.

  Args:
    pose_mesh: grasp pose [px py pz qw qx qy qz] in the object-mesh frame.
    pickup: run the pickup test's full hold and compute its metrics.
    acceleration_fork: also return the state after pickup at F_p (linear/angular tests).
    reorient_fork: also return the state after a pickup at max(F_p, F_slip) (reorientation);
      the squeeze is forked at F_p convergence, not re-simulated.
  Returns:
    (result, acceleration fork or None, reorientation fork or None); a fork is None when its
    pickup failed.
  """
  started = wallclock.perf_counter()
  pose_world = np.asarray(pose_mesh, dtype=np.float64).copy()
  pose_world[:3] += gm.offset
  run = GraspRun(gm, pose_world)
  result = PickupResult(status=GraspStatus.OK)
  forks = [None, None]
  try:
    converged = _squeeze(run, result)
    if converged:
      squeezed = run.snapshot()
      if pickup or acceleration_fork:
        forks[0] = _lift(run, result, full_hold=pickup, fork=acceleration_fork, dynamic=dynamic)
      # A grasp that dropped the object in pickup has no dynamic results (NaN, not a number from
      # a stronger squeeze the pickup never had).
      if reorient_fork and result.status is GraspStatus.OK:
        forks[1] = _reorient_fork(gm, squeezed, dynamic)
  except _Diverged as diverged:
    result = PickupResult(status=GraspStatus.SIM_FAILED, failure_reason=diverged.reason, features=result.features)
    forks = [None, None]
  result.sim_time = float(run.data.time)
  result.wall_time = wallclock.perf_counter() - started
  result.solver_warnings = run.saturated_steps
  return result, forks[0], forks[1]


def _squeeze(run: GraspRun, result: PickupResult) -> bool:
  """Closes and squeezes to F_p; fills the features and at-force arrays. False on failure."""
  gm, data = run.gm, run.data
  if run.hand_touches_object():
    result.status, result.failure_reason = GraspStatus.INITIAL_COLLISION, "hand intersects the object at the grasp pose"
    return False
  contacts = _squeeze_until_converged(run, result)
  if contacts is None:
    return False
  result.squeeze_time = float(data.time)
  at_force = node_positions(gm, data)
  features = _features(run, contacts)
  record_at_force(gm, result, features, at_force, force=float(run.squeeze.filtered_force[0].sum()))
  return True


def record_at_force(
  gm: GraspModel, result: PickupResult, features: GraspFeatures, at_force: np.ndarray, *, force: float
) -> None:
  """Fills the features, per-finger values and pre-contact / at-force arrays of a converged squeeze.

  at_force: node positions at convergence, world [m], shape (n, 3); force: total filtered closing
  force [N]. The HDF5 gripper distance is the features' pad-to-surface gripper_sep. Shared by the C
  and Warp backends.
  """
  result.features = features.as_row()
  result.per_finger = {
    "pure_distances": features.pure_dist,
    "perp_distances": features.perp_dist,
    "edge_distances": features.edge_dist,
    "num_gripper_contacts": features.num_contacts,
  }
  result.gripper_distance_at_force = features.gripper_sep
  result.gripper_force_at_force = force
  pre = stress_summary(gm.material, gm.reference, gm.pre_contact_positions)
  at = stress_summary(gm.material, gm.reference, at_force)
  result.arrays.update(
    pre_contact_positions=gm.pre_contact_positions - gm.offset,
    positions_at_force=at_force - gm.offset,
    pre_contact_stresses=pre.von_mises,
    stresses_at_force=at.von_mises,
    pre_contact_se=np.asarray(pre.strain_energy),
    se_at_force=np.asarray(at.strain_energy),
  )


def _squeeze_until_converged(run: GraspRun, result: PickupResult | None) -> sensing.FingerContacts | None:
  gm, data, cfg = run.gm, run.data, run.gm.protocol.squeeze
  phase = squeeze_law.SqueezePhase
  contacts = run.contacts()
  while run.squeeze.phase[0] != phase.CONVERGED:
    state = run.squeeze
    if state.phase[0] == phase.CLOSING:
      if data.time > cfg.close_timeout or np.any((data.qpos[gm.hand.finger_qpos] <= 1e-4) & ~contacts.in_contact):
        if result is not None:
          result.status = GraspStatus.NO_CONTACT
          result.failure_reason = squeeze_law.closing_failure_reason(float(data.time), cfg)
        return None
    elif data.time - state.contact_time[0] > cfg.squeeze_timeout:
      if result is not None:
        result.status = GraspStatus.SQUEEZE_TIMEOUT
        result.failure_reason = f"force did not converge within {cfg.squeeze_timeout:g} s"
      return None
    run.step(contacts)
    contacts = run.contacts()
  return contacts


def _lift(run: GraspRun, result: PickupResult, *, full_hold: bool, fork: bool, dynamic: DynamicConfig) -> Fork | None:
  """Lowers the platform at constant speed and holds; returns the fork taken fork_delay after the
  platform reached its lowest point (None if not asked for or if the object was dropped by then)."""
  gm, data = run.gm, run.data
  cfg = gm.protocol
  t0 = float(data.time)
  lowering = cfg.pickup.lowering_time
  fork_time = t0 + lowering + dynamic.fork_delay
  end = t0 + lowering + (cfg.pickup.hold_time if full_hold else dynamic.fork_delay)
  relative0 = None
  taken = None
  lost_since = np.full(2, np.nan)
  steps_off_platform = 0
  contacts = run.contacts()
  while data.time < end:
    run.platform_target = -min(cfg.pickup.platform_speed * (data.time - t0), cfg.pickup.platform_drop)
    run.step(contacts)
    contacts = run.contacts()
    lost_since = np.where(contacts.in_contact, np.nan, np.where(np.isnan(lost_since), data.time, lost_since))
    if np.any(data.time - lost_since > cfg.pickup.contact_loss_grace):
      result.status = GraspStatus.DROPPED
      result.failure_reason = "a finger lost all contact during pickup"
      result.pickup_success = 0.0
      return None
    off = not run.object_on_platform()
    steps_off_platform = steps_off_platform + 1 if off else 0
    if relative0 is None and data.time >= t0 + lowering:
      relative0 = _object_on_pads(run)
    if fork and taken is None and data.time >= fork_time - 1e-9:
      taken = run.fork() if off else None
    if (
      full_hold
      and cfg.pickup.success_rule is PickupSuccessRule.REFERENCE_STEPS
      and steps_off_platform >= cfg.pickup.reference_steps
      and (taken is not None or not fork)
    ):
      break
  if not full_hold:
    if fork and taken is None and result.status is GraspStatus.OK:
      result.status = GraspStatus.DROPPED
      result.failure_reason = "the object still touched the platform when the dynamic tests were to start"
      result.pickup_success = 0.0
    return taken

  lifted = not run.object_on_platform()
  result.pickup_success = float(lifted and bool(np.all(contacts.in_contact)))
  if not lifted:
    result.status, result.failure_reason = GraspStatus.DROPPED, "the object is still on the platform"
  if relative0 is not None:
    result.pickup_slip = float(np.linalg.norm(_object_on_pads(run) - relative0))
  under_gravity = node_positions(gm, data)
  gravity = stress_summary(gm.material, gm.reference, under_gravity)
  result.arrays.update(
    positions_under_gravity=under_gravity - gm.offset,
    stresses_under_gravity=gravity.von_mises,
    se_under_gravity=np.asarray(gravity.strain_energy),
    gripper_positions_under_gravity=data.qpos[gm.hand.finger_qpos].copy(),
  )
  if result.pickup_success:
    result.stress_max = float(gravity.stress_max)
    result.strain_energy = float(gravity.strain_energy)
    result.deformation_max = float(max_deformation(gm.pre_contact_positions, under_gravity))
  return taken


def _reorient_fork(gm: GraspModel, squeezed, dynamic: DynamicConfig) -> Fork | None:
  """From the F_p-converged state: raise the squeeze to max(F_p, F_slip), pick up, fork."""
  run = GraspRun.resume(gm, squeezed)
  f_slip = reorient_force(run, dynamic)
  run.squeeze = squeeze_law.raise_target(run.squeeze, time=run.data.time, previous_target=np.array([run.target_force]))
  run.target_force = f_slip
  scratch = PickupResult(status=GraspStatus.OK)
  if _squeeze_until_converged(run, scratch) is None:
    return None
  return _lift(run, scratch, full_hold=False, fork=True, dynamic=dynamic)


def reorient_force(run: GraspRun, dynamic: DynamicConfig = DynamicConfig()) -> float:
  """F_slip [N] of the reorientation test from the run's current finger–object contact patch."""
  gm = run.gm
  contacts = run.contacts()
  points = np.concatenate([p for p in contacts.points if len(p)]) if np.any(contacts.count) else np.zeros((0, 3))
  rotation = run.data.xmat[gm.hand.hand_body].reshape(3, 3)
  return slip_force(
    contact_points=points,
    object_com=object_com(gm, run.data),
    closing_axis=rotation[:, 0],
    mass=gm.mass,
    gravity=float(np.linalg.norm(gm.model.opt.gravity)),
    friction=gm.material.friction,
    target_force=gm.target_force,
    config=dynamic.reorient,
  )


def _object_on_pads(run: GraspRun) -> np.ndarray:
  """Object centre of mass relative to the midpoint of the pads, in the pad plane [m], shape (2,).

  The closing-axis component is dropped: the object and both force-controlled fingers may shift
  together along it without the object moving on the pads.
  """
  data, ids = run.data, run.gm.hand
  rotation = data.xmat[ids.hand_body].reshape(3, 3)
  midpoint = data.site_xpos[ids.pad_sites].mean(axis=0)
  return (rotation.T @ (object_com(run.gm, data) - midpoint))[1:]


def _features(run: GraspRun, contacts: sensing.FingerContacts) -> GraspFeatures:
  data, ids, geometry = run.data, run.gm.hand, FRANKA
  rotation = data.xmat[ids.hand_body].reshape(3, 3)
  pad_centres = data.site_xpos[ids.pad_sites]
  distal = pad_centres + (geometry.distal_edge_z - geometry.pad_centre_z) * rotation[:, 2][None]
  return grasp_features(
    contact_points=contacts.points,
    object_com=object_com(run.gm, run.data),
    hand_rotation=rotation,
    distal_edge_centres=distal,
    contact_separation=float(run.squeeze.contact_separation[0]),
    separation=run.surface_separation(contacts),
  )



@dataclasses.dataclass(kw_only=True)
class DirectionResult:
  """One direction of one dynamic test.

  failure_acceleration: [m/s²] or [rad/s²] (linear/angular; the cap when never lost);
  timed_out: the ramp reached its end without contact loss; positions: node positions at the
  recorded angles, mesh frame [m], shape (4, n, 3) (reorientation; NaN after a drop);
  stresses: von Mises at those states [Pa], shape (4, T); deformation: [m], shape (4,).
  failure_reason: why the direction ended early (a slip during reorientation, or a divergence);
  diverged: the simulation diverged (NaN, a state MuJoCo flags, a runaway: its values are NaN).
  """

  test: DynamicTest
  direction: int
  failure_acceleration: float = np.nan
  timed_out: bool = False
  positions: np.ndarray | None = None
  stresses: np.ndarray | None = None
  deformation: np.ndarray | None = None
  failure_reason: str = ""
  diverged: bool = False
  sim_time: float = 0.0
  wall_time: float = 0.0


class _DynamicConditions:
  """Gravity off (acceleration tests) and the platform out of play, restored on exit.

  Both are model fields (one model serves every grasp of a worker), so each run sets them
  explicitly rather than relying on what a previous run left.
  """

  def __init__(self, gm: GraspModel, *, gravity: bool):
    self.gm, self.gravity = gm, gravity

  def __enter__(self):
    model, platform = self.gm.model, self.gm.platform_geom
    self.saved = (model.opt.gravity.copy(), int(model.geom_contype[platform]), int(model.geom_conaffinity[platform]))
    if not self.gravity:
      model.opt.gravity[:] = 0.0
    model.geom_contype[platform] = 0
    model.geom_conaffinity[platform] = 0
    return self

  def __exit__(self, *exc):
    model, platform = self.gm.model, self.gm.platform_geom
    model.opt.gravity[:], model.geom_contype[platform], model.geom_conaffinity[platform] = self.saved
    return False


def run_direction(
  gm: GraspModel, fork: Fork, test: DynamicTest, direction: int, *, dynamic: DynamicConfig = DynamicConfig()
) -> DirectionResult:
  """Runs one direction of a dynamic test from a fork, fingers frozen, bounded in simulated time."""
  started = wallclock.perf_counter()
  axis = DIRECTIONS[direction]
  model = gm.model
  ids = gm.hand
  data = mujoco.MjData(model)
  mujoco.mj_setState(model, data, fork.state, _STATE)
  result = DirectionResult(test=test, direction=direction)
  dt = model.opt.timestep
  t0 = float(data.time)
  pose0 = fork.hand_pose[None]
  if test is DynamicTest.LINEAR:
    cfg = dynamic.linear
    trajectory = lambda t: linear_jerk_ramp(t - t0, pose0=pose0, direction=axis[None], jerk=cfg.jerk, max_acceleration=cfg.max_acceleration)  # noqa: E731
    duration = cfg.duration
  elif test is DynamicTest.ANGULAR:
    cfg = dynamic.angular
    trajectory = lambda t: angular_jerk_ramp(  # noqa: E731
      t - t0, pose0=pose0, axis=axis[None], pivot=fork.fingertip_midpoint[None], jerk=cfg.jerk, max_acceleration=cfg.max_acceleration
    )
    duration = cfg.duration
  else:
    cfg = dynamic.reorient
    trajectory = lambda t: rotate_about_axis(  # noqa: E731
      t - t0, pose0=pose0, axis=axis[None], pivot=fork.object_com[None], angular_speed=cfg.angular_speed,
      max_angle=cfg.angles[-1], spin_up_time=cfg.spin_up_time,
    )
    ramp_angle = 0.5 * cfg.angular_speed * cfg.spin_up_time
    duration = cfg.spin_up_time + (cfg.angles[-1] - ramp_angle) / cfg.angular_speed + dt
    n, t_count = gm.reference.num_nodes, gm.reference.num_elements
    result.positions = np.full((len(cfg.angles), n, 3), np.nan)
    result.stresses = np.full((len(cfg.angles), t_count), np.nan)
    result.deformation = np.full(len(cfg.angles), np.nan)
    recorded = 0

  grace = gm.protocol.pickup.contact_loss_grace
  limit = gm.protocol.divergence.max_spread * float(spread(gm.reference.nodes))
  gains = control.HandGains.for_timestep(model.opt.timestep)
  lost_since = np.full(2, np.nan)
  loss_time = np.nan
  with _DynamicConditions(gm, gravity=test is DynamicTest.REORIENT):
    for lock, adr, q in zip(ids.finger_locks, ids.finger_qpos, fork.finger_positions):
      model.eq_data[lock, 0] = q - model.qpos0[adr]
      data.eq_active[lock] = 1
    steps = int(np.ceil(duration / dt))
    try:
      for step in range(steps):
        target = discrete_target(trajectory, data.time, dt)
        control.apply_hand_control(model, data, ids, target, gains)
        mujoco.mj_step(model, data)
        # every step: an object thrown apart loses its contacts within a few steps. A slip
        # already under way (a finger's loss clock running) is the test's outcome, and what
        # the object does after it (it can come apart as it leaves the pads) does not undo it.
        torn = torn_apart(gm, data, limit)
        if torn and np.any(np.isfinite(lost_since)):
          loss_time = float(np.nanmin(lost_since)) - t0
          break
        if torn:
          raise _Diverged(torn)
        # every step too, after the spread (the Warp batch's order): torn_apart leaves a NaN
        # spread to this check, and a direction can end (its last angle recorded) between checks
        check_state(data)
        contacts = _contacts(gm, model, data)
        lost_since = np.where(contacts.in_contact, np.nan, np.where(np.isnan(lost_since), data.time, lost_since))
        if np.any(data.time - lost_since > grace):
          loss_time = float(np.nanmin(lost_since)) - t0
          break
        if test is DynamicTest.REORIENT:
          theta = spin_profile(np.array([data.time - t0]), cfg.angular_speed, cfg.angles[-1], cfg.spin_up_time)[0][0]
          while recorded < len(cfg.angles) and theta >= cfg.angles[recorded] - 1e-9:
            nodes = node_positions(gm, data)
            result.positions[recorded] = nodes - gm.offset
            result.stresses[recorded] = stress_summary(gm.material, gm.reference, nodes).von_mises
            result.deformation[recorded] = max_deformation(gm.pre_contact_positions, nodes)
            recorded += 1
          if recorded == len(cfg.angles):
            break
    except _Diverged as diverged:
      result.failure_reason, result.diverged = diverged.reason, True
    finally:
      data.eq_active[ids.finger_locks] = 0
  if test is not DynamicTest.REORIENT and not result.failure_reason:
    result.failure_acceleration, result.timed_out = failure_acceleration(loss_time, cfg)
  elif test is DynamicTest.REORIENT and not np.isnan(loss_time):
    result.failure_reason = "the object slipped out during reorientation"
  result.sim_time = float(data.time - t0)
  result.wall_time = wallclock.perf_counter() - started
  return result


def _contacts(gm: GraspModel, model: mujoco.MjModel, data: mujoco.MjData) -> sensing.FingerContacts:
  if gm.object_geoms is None:
    return sensing.finger_contacts(model, data, gm.hand, flex_id=gm.flex_id)
  return sensing.finger_contacts(model, data, gm.hand, object_geoms=gm.object_geoms)
