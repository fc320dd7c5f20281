"""Hand trajectories of the protocol's tests, as pure functions of simulated time t [s].

Every function is vectorized over worlds: t is a scalar or shape (nworld,), vectors are (3,) or
(nworld, 3), poses (7,) or (nworld, 7); the result is a HandTarget with a leading nworld axis.
Time t = 0 is the start of the motion, at `pose0` and at rest; t < 0 holds the start.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from mjdefgrasp.errors import InputError
from mjdefgrasp.hand import rotations
from mjdefgrasp.hand.target import HandTarget

_MIN_AXIS_NORM = 1e-9  # shorter direction vectors are rejected as having no direction


def _unit(v: np.ndarray, what: str) -> np.ndarray:
  v = np.atleast_2d(np.asarray(v, dtype=float))
  norm = np.linalg.norm(v, axis=-1, keepdims=True)
  if np.any(norm < _MIN_AXIS_NORM):
    raise InputError(f"{what} must be a non-zero vector")
  return v / norm


def _positive(value: float, what: str) -> float:
  value = float(value)
  if not value > 0:
    raise InputError(f"{what} must be > 0, got {value:g}")
  return value


def _broadcast(t, *arrays):
  t = np.atleast_1d(np.asarray(t, dtype=float))
  n = max([len(t)] + [len(a) for a in arrays])
  return np.broadcast_to(t, (n,)), [np.broadcast_to(a, (n, a.shape[-1])) for a in arrays]


def jerk_profile(t: np.ndarray, jerk: float, max_acceleration: float):
  """Scalar motion from rest with constant jerk until max_acceleration, then constant acceleration.

  Returns (s, ṡ, s̈) at times t: s = jt³/6 while jt < a_max.
  """
  t = np.maximum(np.asarray(t, dtype=float), 0.0)
  t_ramp = max_acceleration / jerk
  tr = np.minimum(t, t_ramp)
  dt = t - tr  # time spent at constant acceleration
  acc = jerk * tr
  vel = 0.5 * jerk * tr**2 + max_acceleration * dt
  pos = jerk * tr**3 / 6.0 + 0.5 * jerk * tr**2 * dt + 0.5 * max_acceleration * dt**2
  return pos, vel, acc


def spin_profile(t: np.ndarray, speed: float, max_angle: float, spin_up_time: float):
  """Angle with constant angular acceleration over spin_up_time, then `speed`, stopping at max_angle.

  Returns (θ, θ̇, θ̈). The stop at max_angle is immediate (velocity steps to 0): the protocol records
  states at given angles and ends there.
  """
  t = np.maximum(np.asarray(t, dtype=float), 0.0)
  if spin_up_time > 0:
    ramp = speed / spin_up_time
    tr = np.minimum(t, spin_up_time)
    theta = 0.5 * ramp * tr**2 + speed * (t - tr)
    theta_dot = ramp * tr
    theta_ddot = np.where(t < spin_up_time, ramp, 0.0)
  else:
    theta, theta_dot, theta_ddot = speed * t, np.full_like(t, speed), np.zeros_like(t)
  done = theta >= max_angle
  return (
    np.where(done, max_angle, theta),
    np.where(done, 0.0, theta_dot),
    np.where(done, 0.0, theta_ddot),
  )


def rotation_about_point(pose0, axis, pivot, theta, theta_dot, theta_ddot) -> HandTarget:
  """Hand carried rigidly by a rotation of angle θ(t) about the world line (pivot, axis).

  pose0: start pose (nworld, 7); axis: unit vectors (nworld, 3); pivot [m] (nworld, 3);
  theta [rad], theta_dot [rad/s], theta_ddot [rad/s²]: shape (nworld,).
  """
  pose0 = np.atleast_2d(np.asarray(pose0, dtype=float))
  spin = rotations.from_rotvec(axis * theta[:, None])
  r = rotations.rotate(spin, pose0[:, :3] - pivot)  # origin relative to the pivot, now
  omega = axis * theta_dot[:, None]
  alpha = axis * theta_ddot[:, None]
  return HandTarget(
    position=pivot + r,
    quat=rotations.normalize(rotations.mul(spin, pose0[:, 3:])),
    linear_velocity=rotations.cross(omega, r),
    angular_velocity=omega,
    linear_acceleration=rotations.cross(alpha, r) + rotations.cross(omega, rotations.cross(omega, r)),
    angular_acceleration=alpha,
  )


def rotate_about_axis(
  t,
  *,
  pose0: np.ndarray,
  axis: np.ndarray,
  pivot: np.ndarray,
  angular_speed: float,
  max_angle: float,
  spin_up_time: float = 0.0,
) -> HandTarget:
  """Reorientation test: rotation about a world axis through a world point (e.g. the object's
  centre of mass) at angular_speed [rad/s] (paper: 3) until max_angle [rad] (paper: π).

  spin_up_time [s]: reach angular_speed with constant angular acceleration over this time instead
  of a velocity step (0: step, as in the paper).
  """
  speed = _positive(angular_speed, "angular speed")
  max_angle = _positive(max_angle, "maximum angle")
  if spin_up_time < 0:
    raise InputError(f"spin-up time must be >= 0 s, got {spin_up_time:g}")
  axis = _unit(axis, "rotation axis")
  pose0 = np.atleast_2d(np.asarray(pose0, dtype=float))
  pivot = np.atleast_2d(np.asarray(pivot, dtype=float))
  t, (pose0, axis, pivot) = _broadcast(t, pose0, axis, pivot)
  theta = spin_profile(t, speed, max_angle, float(spin_up_time))
  return rotation_about_point(pose0, axis, pivot, *theta)


def linear_jerk_ramp(
  t, *, pose0: np.ndarray, direction: np.ndarray, jerk: float, max_acceleration: float
) -> HandTarget:
  """Linear acceleration test: translation along `direction` with constant jerk [m/s³] (paper:
  1000) until max_acceleration [m/s²] (paper: 50), then constant acceleration; no rotation."""
  jerk = _positive(jerk, "jerk")
  a_max = _positive(max_acceleration, "maximum acceleration")
  direction = _unit(direction, "acceleration direction")
  pose0 = np.atleast_2d(np.asarray(pose0, dtype=float))
  t, (pose0, direction) = _broadcast(t, pose0, direction)
  s, v, a = jerk_profile(t, jerk, a_max)
  zero = np.zeros_like(direction)
  return HandTarget(
    position=pose0[:, :3] + direction * s[:, None],
    quat=pose0[:, 3:].copy(),
    linear_velocity=direction * v[:, None],
    angular_velocity=zero,
    linear_acceleration=direction * a[:, None],
    angular_acceleration=zero,
  )


def angular_jerk_ramp(
  t,
  *,
  pose0: np.ndarray,
  axis: np.ndarray,
  pivot: np.ndarray,
  jerk: float,
  max_acceleration: float,
) -> HandTarget:
  """Angular acceleration test: rotation about the world line (pivot, axis), pivot at the midpoint
  between the fingertips, with constant angular jerk [rad/s³] (paper: 2500) until
  max_acceleration [rad/s²] (paper: 1000), then constant angular acceleration."""
  jerk = _positive(jerk, "angular jerk")
  a_max = _positive(max_acceleration, "maximum angular acceleration")
  axis = _unit(axis, "rotation axis")
  pose0 = np.atleast_2d(np.asarray(pose0, dtype=float))
  pivot = np.atleast_2d(np.asarray(pivot, dtype=float))
  t, (pose0, axis, pivot) = _broadcast(t, pose0, axis, pivot)
  theta = jerk_profile(t, jerk, a_max)
  return rotation_about_point(pose0, axis, pivot, *theta)


def discrete_target(trajectory: Callable[[np.ndarray], HandTarget], t, timestep: float) -> HandTarget:
  """The target at t with velocity and acceleration the simulator's step can follow exactly.

  MuJoCo steps v⁺ = v + h a, q⁺ = q + h v⁺ (the orientation as q⁺ = exp(h ω⁺) q). A continuous
  target's v(t), a(t) sampled each step leave a steady error (½ a h of velocity at constant a:
  0.17 mm at 50 m/s² with the default gains; ~9 mm at 200 rad/s spin). Differencing the target
  poses at t − h, t, t + h instead gives v_n = (p_n − p_{n−1}) / h and a_n = (v_{n+1} − v_n) / h,
  which the step reproduces to round-off when the feed-forward is exact.
  """
  h = _positive(timestep, "timestep")
  t = np.atleast_1d(np.asarray(t, dtype=float))
  before, now, after = trajectory(t - h), trajectory(t), trajectory(t + h)

  def angular(a: HandTarget, b: HandTarget) -> np.ndarray:
    return rotations.to_rotvec(rotations.mul(b.quat, rotations.conj(a.quat))) / h

  v_now = (now.position - before.position) / h
  v_next = (after.position - now.position) / h
  w_now, w_next = angular(before, now), angular(now, after)
  return HandTarget(
    position=now.position,
    quat=now.quat,
    linear_velocity=v_now,
    angular_velocity=w_now,
    linear_acceleration=(v_next - v_now) / h,
    angular_acceleration=(w_next - w_now) / h,
  )
