"""MuJoCo C backend: squeeze and pickup of one grasp on one CPU thread (grasps run in parallel processes).

A ``GraspModel`` is the static part (compiled model with the hand attached, ids, settled object
state, target force); every grasp starts from the settled state with the hand moved to its pose,
so grasps are independent and results do not depend on how they are spread over processes.
"""

from __future__ import annotations

import dataclasses
import time as wallclock

import mujoco
import numpy as np

from mjdefgrasp.dataset.schema import GraspStatus
from mjdefgrasp.hand import control, sensing
from mjdefgrasp.hand.attach import HandIds, attach_hand
from mjdefgrasp.hand.geometry import FRANKA
from mjdefgrasp.hand.target import hold
from mjdefgrasp.material import ElasticModel, Material
from mjdefgrasp.metrics.deformation import max_deformation
from mjdefgrasp.metrics.features import GraspFeatures, grasp_features
from mjdefgrasp.metrics.stress import stress_summary
from mjdefgrasp.protocol import squeeze as squeeze_law
from mjdefgrasp.protocol.config import PickupSuccessRule, ProtocolConfig
from mjdefgrasp.scene.build import FLEX_NAME, Scene
from mjdefgrasp.scene.load import load_spec
from mjdefgrasp.tetra.tetmesh import TetMesh

# Where the hand waits while the object settles: far above the platform, out of every contact.
_PARKED_POSE = np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0])
_STATE = mujoco.mjtState.mjSTATE_INTEGRATION
# Divergence is checked every this many steps (a NaN propagates; a few ms of delay is harmless).
_CHECK_EVERY = 10


@dataclasses.dataclass(frozen=True, kw_only=True)
class GraspModel:
  """Static per-(object, material) simulation data.

  model: compiled scene with the hand; hand: its ids; material, reference: the object's material
  and tetrahedral mesh in the mesh frame; offset: mesh → world [m], shape (3,); mass [kg];
  target_force: F_p [N]; settled_state: mj_getState (INTEGRATION) after settling;
  pre_contact_positions: settled node positions, world [m], shape (n, 3).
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


def prepare(scene: Scene, protocol: ProtocolConfig) -> GraspModel:
  """Compiles the scene with the hand parked and lets the object settle on the platform."""
  spec = load_spec(scene)
  handles = attach_hand(spec, pose_world=_PARKED_POSE, prefix="hand/")
  model = spec.compile()
  ids = handles.ids(model)
  rigid = scene.material.model is ElasticModel.RIGID
  object_body = model.body("object").id if rigid else -1
  object_geoms = np.flatnonzero(model.geom_bodyid == object_body) if rigid else None
  data = mujoco.MjData(model)
  data.ctrl[ids.finger_actuators] = 0.0
  mujoco.mj_forward(model, data)
  settle_steps = int(round(protocol.settle.time / model.opt.timestep))
  for _ in range(settle_steps):
    mujoco.mj_step(model, data)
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
  )
  return dataclasses.replace(gm, pre_contact_positions=node_positions(gm, data))


def object_com(gm: GraspModel, data: mujoco.MjData) -> np.ndarray:
  """Object centre of mass, world [m], shape (3,) (flex vertices carry equal masses)."""
  if gm.object_geoms is None:
    return data.flexvert_xpos.mean(axis=0)
  return data.xipos[gm.object_body].copy()


def node_positions(gm: GraspModel, data: mujoco.MjData) -> np.ndarray:
  """Object node positions, world [m], shape (n, 3); a rigid object carries its mesh nodes along."""
  if gm.object_geoms is None:
    return data.flexvert_xpos.copy()
  rotation = data.xmat[gm.object_body].reshape(3, 3)
  body_origin = data.xpos[gm.object_body]
  return gm.reference.nodes @ rotation.T + body_origin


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
    self.gains = control.HandGains()
    self.squeeze = squeeze_law.initial_state(1)
    self.platform_target = 0.0
    self.steps = 0
    mujoco.mj_forward(self.model, self.data)

  # -- measurements -------------------------------------------------------------------------
  def contacts(self) -> sensing.FingerContacts:
    gm = self.gm
    if gm.object_geoms is None:
      return sensing.finger_contacts(self.model, self.data, gm.hand, flex_id=gm.flex_id)
    return sensing.finger_contacts(self.model, self.data, gm.hand, object_geoms=gm.object_geoms)

  def object_on_platform(self) -> bool:
    contact = self.data.contact
    ncon = self.data.ncon
    if ncon == 0:
      return False
    geoms = contact.geom[:ncon]
    return bool(np.any(geoms == self.gm.platform_geom))

  def hand_touches_object(self) -> bool:
    return bool(np.any(self.contacts().count > 0))

  def separation(self) -> float:
    return float(self.data.qpos[self.gm.hand.finger_qpos].sum())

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
      target_force=np.array([gm.target_force]),
      config=gm.protocol.squeeze,
    )
    data.ctrl[ids.finger_actuators] = ctrl[0]
    data.ctrl[gm.platform_actuator] = self.platform_target
    control.apply_hand_control(self.model, data, ids, self.hold_target, self.gains)
    mujoco.mj_step(self.model, data)
    self.steps += 1
    if self.steps % _CHECK_EVERY == 0:
      self.check_divergence()

  def check_divergence(self) -> None:
    data, limits = self.data, self.gm.protocol.divergence
    if not (np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))):
      raise _Diverged("non-finite state (NaN or inf)")
    if self.gm.object_geoms is None:
      speed = np.abs(data.qvel).max() if data.qvel.size else 0.0
      if speed > limits.max_node_speed:
        raise _Diverged(f"runaway: a degree of freedom moves at {speed:.3g} m/s")
      spread = np.linalg.norm(data.flexvert_xpos - self.pose[:3], axis=1).max()
      if spread > limits.max_node_distance:
        raise _Diverged(f"runaway: object nodes {spread:.3g} m from the hand")

  def solver_warnings(self) -> int:
    return int(sum(self.data.warning[i].number for i in (mujoco.mjtWarning.mjWARN_BADQACC,)))


def run_pickup(gm: GraspModel, pose_mesh: np.ndarray) -> PickupResult:
  """Squeeze to F_p, measure the features, lower the platform, hold; all bounded in simulated time.

  pose_mesh: grasp pose [px py pz qw qx qy qz] in the object-mesh frame.
  """
  started = wallclock.perf_counter()
  pose_world = np.asarray(pose_mesh, dtype=np.float64).copy()
  pose_world[:3] += gm.offset
  run = GraspRun(gm, pose_world)
  result = PickupResult(status=GraspStatus.OK)
  try:
    _simulate_pickup(run, result)
  except _Diverged as diverged:
    result = PickupResult(status=GraspStatus.SIM_FAILED, failure_reason=diverged.reason, features=result.features)
  result.sim_time = float(run.data.time)
  result.wall_time = wallclock.perf_counter() - started
  result.solver_warnings = run.solver_warnings()
  return result


def _simulate_pickup(run: GraspRun, result: PickupResult) -> None:
  gm, data = run.gm, run.data
  cfg = gm.protocol
  dt = run.model.opt.timestep
  if run.hand_touches_object():
    result.status, result.failure_reason = GraspStatus.INITIAL_COLLISION, "hand intersects the object at the grasp pose"
    return

  # Close and squeeze.
  phase = squeeze_law.SqueezePhase
  contacts = run.contacts()
  while True:
    state = run.squeeze
    if state.phase[0] == phase.CONVERGED:
      break
    if state.phase[0] == phase.CLOSING:
      if data.time > cfg.squeeze.close_timeout or np.any(
        (data.qpos[gm.hand.finger_qpos] <= 1e-4) & ~contacts.in_contact
      ):
        result.status = GraspStatus.NO_CONTACT
        result.failure_reason = "a finger closed without touching the object"
        return
    elif data.time - state.contact_time[0] > cfg.squeeze.squeeze_timeout:
      result.status = GraspStatus.SQUEEZE_TIMEOUT
      result.failure_reason = f"force did not converge within {cfg.squeeze.squeeze_timeout:g} s"
      return
    run.step(contacts)
    contacts = run.contacts()

  result.squeeze_time = float(data.time)
  at_force = node_positions(gm, data)
  features = _features(run, contacts)
  result.features = features.as_row()
  result.per_finger = {
    "pure_distances": features.pure_dist,
    "perp_distances": features.perp_dist,
    "edge_distances": features.edge_dist,
    "num_gripper_contacts": features.num_contacts,
  }
  result.gripper_distance_at_force = run.separation()
  result.gripper_force_at_force = float(run.squeeze.filtered_force[0].sum())
  pre = stress_summary(gm.material, gm.reference, gm.pre_contact_positions)
  force = stress_summary(gm.material, gm.reference, at_force)
  result.arrays.update(
    pre_contact_positions=gm.pre_contact_positions - gm.offset,
    positions_at_force=at_force - gm.offset,
    pre_contact_stresses=pre.von_mises,
    stresses_at_force=force.von_mises,
    pre_contact_se=np.asarray(pre.strain_energy),
    se_at_force=np.asarray(force.strain_energy),
  )

  # Pickup: lower the platform at constant speed, then hold.
  t0 = float(data.time)
  lowering = cfg.pickup.lowering_time
  end = t0 + lowering + cfg.pickup.hold_time
  relative0 = None
  lost_since = np.full(2, np.nan)
  steps_off_platform = 0
  while data.time < end:
    run.platform_target = -min(cfg.pickup.platform_speed * (data.time - t0), cfg.pickup.platform_drop)
    run.step(contacts)
    contacts = run.contacts()
    lost_since = np.where(contacts.in_contact, np.nan, np.where(np.isnan(lost_since), data.time, lost_since))
    if np.any(data.time - lost_since > cfg.pickup.contact_loss_grace):
      result.status = GraspStatus.DROPPED
      result.failure_reason = "a finger lost all contact during pickup"
      result.pickup_success = 0.0
      return
    off = not run.object_on_platform()
    steps_off_platform = steps_off_platform + 1 if off else 0
    if relative0 is None and data.time >= t0 + lowering:
      relative0 = _object_on_pads(run)
    if cfg.pickup.success_rule is PickupSuccessRule.REFERENCE_STEPS and steps_off_platform >= cfg.pickup.reference_steps:
      break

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
    separation=run.separation(),
  )

