"""Task-space control of the hand's free joint (the arm it stands in for) and finger freezing.

`hand_control` is a pure function of arrays with a leading world axis: computed-torque PD plus
rigid-body feed-forward. Its output drives the six `hand_drive` motors, whose `jointinparent`
transmission applies a world-frame force at the hand origin and a world-frame torque.
Gravity is not in it: the hand bodies have gravcomp = 1.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from mjdefgrasp.errors import InputError
from mjdefgrasp.hand import rotations
from mjdefgrasp.hand.attach import HandHandles, HandIds
from mjdefgrasp.hand.target import HandTarget


MAX_FREQUENCY_STEP = 0.5
"""Largest ω·h [-] of the hand loops: the defaults' 500 rad/s at 1 ms steps."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class HandGains:
  """Closed-loop dynamics of the hand, the same on every axis (the controller decouples them).

  linear_frequency: natural frequency of the position loop [rad/s].
  angular_frequency: natural frequency of the orientation loop [rad/s].
  damping_ratio: of both loops [-].

  Defaults: 500 rad/s keeps ω·h = 0.5 at h = 1 ms, inside the explicit limit (ω·h < 1 for ζ = 1),
  and makes the static error of an unmodelled load F on the ~1 kg hand F / (m ω²) = 0.04 mm per
  10 N. Measured (tools/hand_tracking.py): a 0.2 kg box gripped at 20 N stays within 0.2 mm /
  0.007 rad through the 50 m/s² and 1000 rad/s² ramps until it slips out; 800 rad/s was worse
  (0.25 mm / 0.012 rad about the approach axis), 300 rad/s too soft (0.017 rad).
  """

  linear_frequency: float = 500.0
  angular_frequency: float = 500.0
  damping_ratio: float = 1.0

  def __post_init__(self):
    for name in ("linear_frequency", "angular_frequency", "damping_ratio"):
      if not getattr(self, name) > 0:
        raise InputError(f"hand gain {name} must be > 0, got {getattr(self, name):g}")

  @classmethod
  def for_timestep(cls, timestep: float) -> HandGains:
    """The default gains, lowered where a step [s] longer than 1 ms would put ω·h above 0.5.

    The loop is explicit (the control is computed from the state at the start of the step), and
    its critically damped velocity term alone turns unstable at ω·h = 1: at 2 ms and 500 rad/s the
    free hand's 1 mm offset blows up, at 250 rad/s it settles (tests/test_hand_control.py).
    """
    if not timestep > 0:
      raise InputError(f"the timestep must be > 0 s, got {timestep:g}")
    default = cls()
    limit = MAX_FREQUENCY_STEP / timestep
    return cls(linear_frequency=min(default.linear_frequency, limit), angular_frequency=min(default.angular_frequency, limit),
               damping_ratio=default.damping_ratio)


@dataclasses.dataclass(frozen=True, kw_only=True)
class HandInertia:
  """Composite rigid-body inertia of the hand (palm and fingers), world frame, per world.

  mass: [kg], shape (nworld,).
  com_offset: centre of mass minus hand origin [m], shape (nworld, 3).
  inertia: inertia tensor about the centre of mass [kg·m²], shape (nworld, 3, 3).
  """

  mass: np.ndarray
  com_offset: np.ndarray
  inertia: np.ndarray


def composite_inertia(
  body_mass: np.ndarray,
  body_inertia: np.ndarray,
  xipos: np.ndarray,
  ximat: np.ndarray,
  origin: np.ndarray,
) -> HandInertia:
  """Combines bodies into one rigid inertia.

  body_mass (b,) [kg]; body_inertia (b, 3) principal moments [kg·m²]; xipos (nworld, b, 3) [m] and
  ximat (nworld, b, 3, 3): world pose of each body's inertial frame; origin (nworld, 3) [m].
  """
  mass = np.sum(body_mass)
  com = np.einsum("b,wbi->wi", body_mass, xipos) / mass
  rel = xipos - com[:, None, :]
  rotated = np.einsum("wbij,bj,wbkj->wbik", ximat, body_inertia, ximat)
  parallel = body_mass[None, :, None, None] * (
    np.einsum("wbi,wbi->wb", rel, rel)[..., None, None] * np.eye(3) - np.einsum("wbi,wbj->wbij", rel, rel)
  )
  return HandInertia(
    mass=np.full(len(com), mass),
    com_offset=com - origin,
    inertia=np.sum(rotated + parallel, axis=1),
  )


def _ids(model: mujoco.MjModel, hand: HandHandles | HandIds) -> HandIds:
  return hand if isinstance(hand, HandIds) else hand.ids(model)


def hand_bodies(ids: HandIds) -> np.ndarray:
  return np.concatenate([[ids.hand_body], ids.finger_bodies])


def hand_inertia(model: mujoco.MjModel, data: mujoco.MjData, hand: HandHandles | HandIds) -> HandInertia:
  """HandInertia of one MjData (nworld = 1) at its current finger opening; needs mj_kinematics."""
  ids = _ids(model, hand)
  bodies = hand_bodies(ids)
  return composite_inertia(
    model.body_mass[bodies],
    model.body_inertia[bodies],
    data.xipos[bodies][None],
    data.ximat[bodies].reshape(1, -1, 3, 3),
    data.qpos[None, ids.free_qpos : ids.free_qpos + 3],
  )


def hand_state(model: mujoco.MjModel, data: mujoco.MjData, hand: HandHandles | HandIds):
  """(pose (1, 7), velocity (1, 6)) of one MjData: [linear, angular] velocity, both world frame.

  MuJoCo's free-joint qvel holds the angular velocity in the body frame; it is rotated here.
  """
  ids = _ids(model, hand)
  pose = data.qpos[ids.free_qpos : ids.free_qpos + 7][None].copy()
  qvel = data.qvel[ids.free_dof : ids.free_dof + 6]
  omega = rotations.rotate(pose[0, 3:], qvel[3:])
  return pose, np.concatenate([qvel[:3], omega])[None]


def hand_control(
  pose: np.ndarray,
  velocity: np.ndarray,
  target: HandTarget,
  gains: HandGains,
  *,
  inertia: HandInertia,
) -> np.ndarray:
  """ctrl of the six hand motors, shape (nworld, 6): world force at the origin [N], world torque [N·m].

  pose (nworld, 7): [position, quaternion]; velocity (nworld, 6): [linear, angular], world frame.
  Commanded accelerations a = a_t + ω_n² e + 2ζω_n ė (position error, rotation vector of
  q_t q⁻¹) are mapped to a wrench through the rigid-body equations about the origin:
  F = m (a + α × c + ω × (ω × c)), τ = c × F + I α + ω × I ω.
  """
  pose = np.atleast_2d(pose)
  velocity = np.atleast_2d(velocity)
  position, quat = pose[:, :3], pose[:, 3:]
  v, omega = velocity[:, :3], velocity[:, 3:]
  kp_lin, kd_lin = gains.linear_frequency**2, 2.0 * gains.damping_ratio * gains.linear_frequency
  kp_ang, kd_ang = gains.angular_frequency**2, 2.0 * gains.damping_ratio * gains.angular_frequency
  rot_error = rotations.to_rotvec(rotations.mul(target.quat, rotations.conj(quat)))
  acc = (
    target.linear_acceleration
    + kp_lin * (target.position - position)
    + kd_lin * (target.linear_velocity - v)
  )
  alpha = target.angular_acceleration + kp_ang * rot_error + kd_ang * (target.angular_velocity - omega)
  c = inertia.com_offset
  mass = inertia.mass[:, None]
  force = mass * (acc + rotations.cross(alpha, c) + rotations.cross(omega, rotations.cross(omega, c)))
  i_omega = np.einsum("wij,wj->wi", inertia.inertia, omega)
  torque = rotations.cross(c, force) + np.einsum("wij,wj->wi", inertia.inertia, alpha) + rotations.cross(omega, i_omega)
  return np.concatenate([force, torque], axis=-1)


def tracking_error(pose: np.ndarray, target: HandTarget) -> tuple[np.ndarray, np.ndarray]:
  """(position error [m], rotation error [rad]), shape (nworld,) each."""
  pose = np.atleast_2d(pose)
  d = np.linalg.norm(target.position - pose[:, :3], axis=-1)
  r = np.linalg.norm(rotations.to_rotvec(rotations.mul(target.quat, rotations.conj(pose[:, 3:]))), axis=-1)
  return d, r


def freeze_fingers(model: mujoco.MjModel, data: mujoco.MjData, hand: HandHandles | HandIds) -> None:
  """Locks both finger joints at their current positions (paper: after pickup).

  Sets the lock equalities' polycoef[0] (a model constant: with several worlds it is per world only
  if the backend batches eq_data) and activates them in `data`. The finger motors keep acting; the
  lock carries the difference.
  """
  ids = _ids(model, hand)
  for eq, adr in zip(ids.finger_locks, ids.finger_qpos):
    model.eq_data[eq, 0] = data.qpos[adr] - model.qpos0[adr]
    data.eq_active[eq] = 1


def release_fingers(model: mujoco.MjModel, data: mujoco.MjData, hand: HandHandles | HandIds) -> None:
  ids = _ids(model, hand)
  data.eq_active[ids.finger_locks] = 0


def apply_hand_control(
  model: mujoco.MjModel,
  data: mujoco.MjData,
  hand: HandHandles | HandIds,
  target: HandTarget,
  gains: HandGains,
) -> np.ndarray:
  """Writes hand_control's output into data.ctrl of one MjData (runs mj_kinematics first)."""
  ids = _ids(model, hand)
  mujoco.mj_kinematics(model, data)
  pose, velocity = hand_state(model, data, ids)
  ctrl = hand_control(pose, velocity, target, gains, inertia=hand_inertia(model, data, ids))[0]
  data.ctrl[ids.hand_actuators] = ctrl
  return ctrl
