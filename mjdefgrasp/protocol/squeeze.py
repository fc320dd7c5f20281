"""Squeeze controller: a pure function of the simulated finger state and time, vectorized over worlds.

Per world and finger: velocity-servo closing until contact; once both fingers touch, the finger
force set point ramps to F_p / 2 and an integral term on the low-pass filtered contact force
removes what the feed-forward misses; converged when both filtered forces stay within tolerance of
F_p / 2 for a settle window. The same law then holds the force through pickup.
"""

from __future__ import annotations

import dataclasses
import enum

import numpy as np

from mjdefgrasp.protocol.config import SqueezeConfig


class SqueezePhase(enum.IntEnum):
  CLOSING = 0  # at least one finger not yet in contact
  SQUEEZING = 1  # both touched; force rising to the set point
  CONVERGED = 2  # force held at the set point


@dataclasses.dataclass(frozen=True, kw_only=True)
class SqueezeState:
  """Controller state, one row per world.

  phase: SqueezePhase, shape (nworld,).
  contact_time: time both fingers first touched [s], NaN before, shape (nworld,).
  contact_separation: pad-to-surface finger separation then [m] (`surface_separation`), NaN
    before, shape (nworld,).
  filtered_force: low-passed closing-axis contact force per finger [N], shape (nworld, 2).
  integral: integral correction per finger [N], shape (nworld, 2).
  within_since: start of the current within-tolerance stretch [s], NaN if outside, shape (nworld,).
  ramp_from: per-finger set point the ramp starts from [N], shape (nworld,) (0 at first contact;
    the current set point when the target force is raised, e.g. to F_slip).
  converged_time: [s], NaN before convergence, shape (nworld,).
  """

  phase: np.ndarray
  contact_time: np.ndarray
  contact_separation: np.ndarray
  filtered_force: np.ndarray
  integral: np.ndarray
  within_since: np.ndarray
  converged_time: np.ndarray
  ramp_from: np.ndarray


def initial_state(nworld: int) -> SqueezeState:
  nan = np.full(nworld, np.nan)
  return SqueezeState(
    phase=np.full(nworld, SqueezePhase.CLOSING, dtype=np.int64),
    contact_time=nan.copy(),
    contact_separation=nan.copy(),
    filtered_force=np.zeros((nworld, 2)),
    integral=np.zeros((nworld, 2)),
    within_since=nan.copy(),
    converged_time=nan.copy(),
    ramp_from=np.zeros(nworld),
  )


def surface_separation(
  *, finger_position: np.ndarray, finger_velocity: np.ndarray, finger_depth: np.ndarray, timestep: float
) -> np.ndarray:
  """Finger separation measured where the pads meet the object's surface [m], shape (nworld,).

  The contacts of a step are found before MuJoCo moves the joints by h·q̇, and each pad then sinks
  into the object by its contact depth (soft contacts). Undoing both gives the separation a
  gripper with hard pads would read: it does not jump by a step's travel at first contact, and a
  rigid object's squeeze does not show the contacts' own compression.

  Args:
    finger_position: finger joint q after the step [m], shape (nworld, 2).
    finger_velocity: dq/dt the step integrated [m/s], shape (nworld, 2).
    finger_depth: each finger's deepest contact depth in that step's contacts [m], shape (nworld, 2).
    timestep: [s].
  """
  surface = np.asarray(finger_position) - timestep * np.asarray(finger_velocity) + np.asarray(finger_depth)
  return surface.sum(axis=-1)


def closing_failure_reason(time: float, config: SqueezeConfig) -> str:
  """Why closing ended without both fingers on the object, at simulated `time` [s]: past
  config.close_timeout (a finger held off by something else, or closing too slowly), or a finger
  that closed fully on nothing."""
  if time > config.close_timeout:
    return f"the fingers did not both touch the object within {config.close_timeout:g} s"
  return "a finger closed without touching the object"


def raise_target(state: SqueezeState, *, time: float, previous_target: np.ndarray) -> SqueezeState:
  """Restarts the force ramp at `time` from the set point of `previous_target` (F [N], (nworld,))."""
  nworld = len(state.phase)
  return dataclasses.replace(
    state,
    phase=np.full(nworld, SqueezePhase.SQUEEZING, dtype=np.int64),
    contact_time=np.full(nworld, float(time)),
    within_since=np.full(nworld, np.nan),
    converged_time=np.full(nworld, np.nan),
    ramp_from=0.5 * np.asarray(previous_target, dtype=np.float64),
  )


def squeeze_step(
  state: SqueezeState,
  *,
  time: float,
  timestep: float,
  finger_position: np.ndarray,
  finger_velocity: np.ndarray,
  finger_force: np.ndarray,
  in_contact: np.ndarray,
  finger_depth: np.ndarray,
  target_force: np.ndarray,
  config: SqueezeConfig,
) -> tuple[np.ndarray, SqueezeState]:
  """One control step.

  Args:
    state: controller state before this step.
    time: simulated time [s].
    timestep: [s].
    finger_position: finger joint q, pad distance from the centre plane [m], shape (nworld, 2).
    finger_velocity: dq/dt [m/s] (negative when closing), shape (nworld, 2).
    finger_force: measured closing-axis contact force per finger [N], shape (nworld, 2).
    in_contact: finger touches the object, shape (nworld, 2), bool.
    finger_depth: deepest contact depth per finger [m], shape (nworld, 2).
    target_force: F_p, the total squeezing force [N], shape (nworld,).
    config: controller parameters.

  Returns:
    (finger motor forces [N], shape (nworld, 2); the new state).
  """
  alpha = timestep / (config.filter_time_constant + timestep)
  filtered = state.filtered_force + alpha * (finger_force - state.filtered_force)
  both = np.all(in_contact, axis=1)
  set_point = 0.5 * np.asarray(target_force, dtype=np.float64)

  closing = state.phase == SqueezePhase.CLOSING
  starts = closing & both
  contact_time = np.where(starts, time, state.contact_time)
  separation = surface_separation(
    finger_position=finger_position, finger_velocity=finger_velocity, finger_depth=finger_depth, timestep=timestep
  )
  contact_separation = np.where(starts, separation, state.contact_separation)
  phase = np.where(starts, SqueezePhase.SQUEEZING, state.phase)

  # Closing: drive each free finger at closing_speed; a finger that touched first only rests on
  # the object so it does not push it across the platform before the other arrives.
  closing_speed = -finger_velocity
  servo = np.clip(config.speed_gain * (config.closing_speed - closing_speed), 0.0, config.max_finger_force)
  closing_ctrl = np.where(in_contact, config.contact_force, servo)

  # Squeezing and holding: ramped feed-forward plus integral of the filtered force error.
  ramp = np.clip((time - contact_time) / config.force_ramp_time, 0.0, 1.0)
  ramp = np.where(np.isnan(ramp), 0.0, ramp)
  command = (state.ramp_from + (set_point - state.ramp_from) * ramp)[:, None]
  active = phase != SqueezePhase.CLOSING
  integral = np.where(
    active[:, None], state.integral + config.integral_gain * (command - filtered) * timestep, 0.0
  )
  limit = 0.5 * set_point[:, None]
  integral = np.clip(integral, -limit, limit)
  force_ctrl = np.clip(command + integral, 0.0, config.max_finger_force)
  ctrl = np.where(active[:, None], force_ctrl, closing_ctrl)

  within = (
    active
    & (ramp >= 1.0)
    & both
    & np.all(np.abs(filtered - set_point[:, None]) <= config.tolerance * set_point[:, None], axis=1)
  )
  within_since = np.where(within, np.where(np.isnan(state.within_since), time, state.within_since), np.nan)
  settled = within & (time - within_since >= config.settle_window) & (phase == SqueezePhase.SQUEEZING)
  converged_time = np.where(settled, time, state.converged_time)
  phase = np.where(settled, SqueezePhase.CONVERGED, phase)

  return ctrl, SqueezeState(
    phase=phase.astype(np.int64),
    contact_time=contact_time,
    contact_separation=contact_separation,
    filtered_force=filtered,
    integral=integral,
    within_since=within_since,
    converged_time=converged_time,
    ramp_from=state.ramp_from,
  )
