"""Reorientation and linear/angular acceleration tests: parameters and pure functions.

All three start from the grasp's state just after pickup (the state is forked, not re-simulated)
with the finger joints frozen (paper: "frozen immediately after pickup to maintain the gripper
separation"). Simulated time bounds every run.
"""

from __future__ import annotations

import dataclasses
import enum
import math

import numpy as np

from mjdefgrasp.errors import InputError
from mjdefgrasp.protocol.checks import require


class DynamicTest(enum.Enum):
  REORIENT = "reorient"
  LINEAR = "linear"
  ANGULAR = "angular"


@dataclasses.dataclass(frozen=True, kw_only=True)
class ReorientConfig:
  """Rotation about each direction through the object's centre of mass, under gravity.

  angular_speed: [rad/s] (paper 3); angles: states recorded at these angles [rad];
  spin_up_time: constant angular acceleration up to angular_speed over this time [s] (a velocity
    step would be an impulse on the grasp); slip_safety: factor on the two-point-contact estimate
    (paper 1.3); max_force_factor: F_slip cap as a multiple of F_p (PROTOCOL.md: 10);
  min_patch_length: below this patch length [m] the two-point model is degenerate and F_slip
    takes its cap (the reference code produced NaN there).
  """

  angular_speed: float = 3.0
  angles: tuple[float, ...] = (np.pi / 4, np.pi / 2, 3 * np.pi / 4, np.pi)
  spin_up_time: float = 0.05
  slip_safety: float = 1.3
  max_force_factor: float = 10.0
  min_patch_length: float = 1e-3

  def __post_init__(self):
    require(self, positive=("angular_speed", "slip_safety", "max_force_factor"),
            non_negative=("spin_up_time", "min_patch_length"))
    numbers = len(self.angles) > 0 and all(
      isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a) for a in self.angles)
    if not (numbers and self.angles[0] > 0 and all(a < b for a, b in zip(self.angles, self.angles[1:]))):
      raise InputError(f"angles must be increasing finite angles > 0 [rad], got {self.angles!r}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class AccelerationConfig:
  """A constant-jerk ramp along (linear) or about (angular) each direction, gravity off.

  jerk: [m/s³] or [rad/s³]; max_acceleration: cap [m/s²] or [rad/s²], the failure value when the
  grasp never fails; hold_at_max: run on at the cap this long before declaring no failure [s].
  """

  jerk: float
  max_acceleration: float
  hold_at_max: float = 0.05

  def __post_init__(self):
    require(self, positive=("jerk", "max_acceleration"), non_negative=("hold_at_max",))

  @property
  def duration(self) -> float:
    return self.max_acceleration / self.jerk + self.hold_at_max

  def acceleration_at(self, t: np.ndarray) -> np.ndarray:
    return np.minimum(self.jerk * np.maximum(np.asarray(t, dtype=np.float64), 0.0), self.max_acceleration)


PAPER_LINEAR = AccelerationConfig(jerk=1000.0, max_acceleration=50.0)
REFERENCE_LINEAR = AccelerationConfig(jerk=100.0, max_acceleration=50.0)
# paper: 1000 rad/s² = the 50 m/s² linear cap over the 0.04 m finger travel; reference code 1250
PAPER_ANGULAR = AccelerationConfig(jerk=2500.0, max_acceleration=1000.0)
REFERENCE_ANGULAR = AccelerationConfig(jerk=2500.0, max_acceleration=1250.0)


@dataclasses.dataclass(frozen=True, kw_only=True)
class DynamicConfig:
  """fork_delay: after the platform reached its lowest point, the state is forked this much
  later [s] (the object has left the platform and settled in the hand)."""

  reorient: ReorientConfig = ReorientConfig()
  linear: AccelerationConfig = PAPER_LINEAR
  angular: AccelerationConfig = PAPER_ANGULAR
  fork_delay: float = 0.2

  def __post_init__(self):
    require(self, non_negative=("fork_delay",))

  @classmethod
  def reference(cls) -> DynamicConfig:
    """The reference code's ramps where they differ from the paper (linear jerk 100 m/s³,
    angular cap 1250 rad/s²); the partner of ProtocolConfig.reference()."""
    return cls(linear=REFERENCE_LINEAR, angular=REFERENCE_ANGULAR)


def slip_force(
  *,
  contact_points: np.ndarray,
  object_com: np.ndarray,
  closing_axis: np.ndarray,
  mass: float,
  gravity: float,
  friction: float,
  target_force: float,
  config: ReorientConfig,
) -> float:
  """F_slip [N], the squeeze that resists rotational slip under gravity, in [F_p, cap·F_p].

  The contact patch (both fingers' contact points, projected on the pad plane) is modelled as two
  point contacts opposing the gravity moment: with R the distance from the projected centre of
  mass to the far patch extreme and r the patch length, F2 = R m g / r, F1 = m g + F2 and
  F_slip = safety (F1 + F2) / μ.

  contact_points: world positions [m], shape (k, 3); object_com: [m], shape (3,);
  closing_axis: unit vector, shape (3,).
  """
  cap = config.max_force_factor * target_force
  points = np.asarray(contact_points, dtype=np.float64).reshape(-1, 3)
  if len(points) < 2:
    return cap
  axis = np.asarray(closing_axis, dtype=np.float64)
  axis = axis / np.linalg.norm(axis)
  centre = points.mean(axis=0)

  def in_plane(p):
    d = np.asarray(p) - centre
    return d - np.outer(d @ axis, axis) if d.ndim == 2 else d - (d @ axis) * axis

  flat = in_plane(points)
  patch_length = float(np.max(np.linalg.norm(flat[:, None] - flat[None], axis=-1)))
  if patch_length < config.min_patch_length:
    return cap
  com = in_plane(object_com)
  far = float(np.max(np.linalg.norm(flat - com[None], axis=1)))
  weight = mass * gravity
  f2 = far * weight / patch_length
  f1 = weight + f2
  estimate = config.slip_safety * (f1 + f2) / max(friction, 1e-9)
  return float(np.clip(estimate, target_force, cap))


def failure_acceleration(loss_time: float, config: AccelerationConfig) -> tuple[float, bool]:
  """(failure acceleration, timed_out) from the start time of the first contact loss [s]
  (NaN: never lost → the cap, timed_out = True)."""
  if np.isnan(loss_time):
    return config.max_acceleration, True
  return float(config.acceleration_at(loss_time)), False
