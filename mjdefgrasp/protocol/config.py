"""The grasp protocol as data: every parameter of PROTOCOL.md, paper values by default.

Where the DefGraspSim paper and its reference code disagree, the paper is the default and the
code's value is a named option (``ProtocolConfig.reference()``).
"""

from __future__ import annotations

import dataclasses
import enum
import math

from mjdefgrasp.errors import InputError
from mjdefgrasp.protocol.checks import require


class ForceRule(enum.Enum):
  """How the target squeezing force F_p follows from the object."""

  PAPER = "paper"  # F_p = 1.3 m g / μ
  REFERENCE = "reference"  # F_p = (1 + log10(E) / 10) m g / μ (reference code)


class PickupSuccessRule(enum.Enum):
  PAPER_HOLD = "paper"  # both fingers keep contact for the whole hold (5 s) after lift-off
  REFERENCE_STEPS = "reference"  # reference code: 50 steps off the platform


@dataclasses.dataclass(frozen=True, kw_only=True)
class SqueezeConfig:
  """Close, detect contact, force-control to F_p, converge.

  Attributes:
    force_rule: F_p formula.
    safety_factor: factor on m g / μ under ForceRule.PAPER [-].
    closing_speed: finger speed before contact [m/s].
    speed_gain: finger velocity servo gain before contact [N·s/m] (motor force per speed error).
    contact_force: closing force held by a finger that touched first, until both touch [N].
    force_ramp_time: time to ramp each finger's set point from contact to F_p / 2 [s].
    integral_gain: integral gain on the filtered force error [1/s] (ctrl += k ∫ e dt).
    filter_time_constant: first-order low-pass on the measured finger force [s].
    tolerance: converged when each filtered finger force is within this fraction of F_p / 2 [-]...
    settle_window: ...continuously for this long, with both fingers in contact [s].
    close_timeout: simulated time allowed from start to both fingers in contact [s].
    squeeze_timeout: simulated time allowed from both-in-contact to convergence [s].
    max_finger_force: cap on each finger's motor command [N]; at most the finger motors'
      ctrlrange (hand/mjcf.py FINGER_FORCE_MAX, 100 N), which prepare checks.
  """

  force_rule: ForceRule = ForceRule.PAPER
  safety_factor: float = 1.3
  closing_speed: float = 0.1
  speed_gain: float = 5.0
  contact_force: float = 0.05
  force_ramp_time: float = 0.2
  integral_gain: float = 5.0
  filter_time_constant: float = 0.01
  tolerance: float = 0.05
  settle_window: float = 0.05
  close_timeout: float = 1.0
  squeeze_timeout: float = 2.0
  max_finger_force: float = 100.0

  def __post_init__(self):
    require(self, positive=("safety_factor", "closing_speed", "speed_gain", "tolerance", "close_timeout",
                            "squeeze_timeout", "max_finger_force"),
            non_negative=("contact_force", "force_ramp_time", "integral_gain", "filter_time_constant", "settle_window"))

  def target_force(self, *, mass: float, friction: float, young: float, gravity: float) -> float:
    """F_p, the total squeezing force [N] (each finger's set point is F_p / 2)."""
    weight_over_mu = mass * gravity / max(friction, 1e-9)
    if self.force_rule is ForceRule.PAPER:
      return self.safety_factor * weight_over_mu
    return (1.0 + math.log10(young) / 10.0) * weight_over_mu


@dataclasses.dataclass(frozen=True, kw_only=True)
class PickupConfig:
  """Lower the platform while holding the squeeze, then hold.

  Attributes:
    platform_speed: lowering speed [m/s] (reference 0.08).
    platform_drop: how far the platform is lowered [m].
    hold_time: hold after the platform reached its lowest point [s] (paper 5 s).
    success_rule: paper (hold) or reference (50 steps).
    reference_steps: steps off the platform for the reference rule.
    contact_loss_grace: a finger may lose all contact this long before the grasp counts as
      dropped [s] (one-step flickers of a contact are numerical, not a drop).
  """

  platform_speed: float = 0.08
  platform_drop: float = 0.04
  hold_time: float = 5.0
  success_rule: PickupSuccessRule = PickupSuccessRule.PAPER_HOLD
  reference_steps: int = 50
  contact_loss_grace: float = 0.02

  def __post_init__(self):
    require(self, positive=("platform_speed", "platform_drop"), non_negative=("hold_time", "contact_loss_grace"))
    if isinstance(self.reference_steps, bool) or not isinstance(self.reference_steps, int) or self.reference_steps < 1:
      raise InputError(f"reference_steps must be a whole number >= 1, got {self.reference_steps!r}")

  @property
  def lowering_time(self) -> float:
    return self.platform_drop / self.platform_speed


@dataclasses.dataclass(frozen=True, kw_only=True)
class SettleConfig:
  """The object settles on the platform before any grasp (shared by all grasps of a scene).

  time: simulated settling time [s]; max_speed: largest node speed accepted as settled [m/s]
  (settling goes on past `time`, step by step, until the nodes are this slow); max_time: the most
  simulated settling time [s]; max_turn: largest rigid turn [rad] and max_slide: largest
  horizontal slide [m] of the object from where it was placed (grasp poses reach the world
  through a translation only, so beyond these they no longer fit the object). An object still
  faster than max_speed at max_time, or past max_turn or max_slide, is refused (InputError).
  """

  time: float = 0.3
  max_speed: float = 0.05
  max_time: float = 1.0
  max_turn: float = math.radians(3.0)
  max_slide: float = 0.003

  def __post_init__(self):
    require(self, non_negative=("time", "max_time"), limits=("max_speed", "max_turn", "max_slide"))


@dataclasses.dataclass(frozen=True, kw_only=True)
class DivergenceConfig:
  """A squeeze and pickup of a flex object counts as diverged (status sim_failed) beyond these
  bounds; a state that is not finite, or that MuJoCo flags as bad, fails any run.

  max_node_speed: largest speed of any degree of freedom [m/s] (the object's nodes, and the
  hand's joints, whose hinges' rates in rad/s are held to the same number); max_node_distance:
  of any object node from the hand origin [m].
  max_spread: in a dynamic-test direction, the largest distance of an object node from the
  nodes' centroid, as a multiple of that distance at rest [-], checked every step. The hand
  there moves at metres per second and hundreds of rad/s on purpose, so the speed and
  hand-distance bounds cannot tell a runaway from the test; an object torn apart spreads, one
  that is sound cannot double its size without 100 % strain. Beyond it the direction is
  diverged (its test's metric NaN, named in the grasp's failure_reason), unless a finger's
  contact-loss clock is already running: then the slip under way is the outcome, as the object
  can come apart as it leaves the pads (the box of the angular parity test in
  tests/test_backend_warp_dynamic.py does on MuJoCo Warp; that test fails when this counts as a
  divergence).
  """

  max_node_speed: float = 5.0
  max_node_distance: float = 0.5
  max_spread: float = 2.0

  def __post_init__(self):
    require(self, limits=("max_node_speed", "max_node_distance", "max_spread"))
    if self.max_spread <= 1.0:
      raise InputError(f"max_spread must be a number > 1 (a multiple of the rest size; inf: no limit), got {self.max_spread!r}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class ProtocolConfig:
  squeeze: SqueezeConfig = SqueezeConfig()
  pickup: PickupConfig = PickupConfig()
  settle: SettleConfig = SettleConfig()
  divergence: DivergenceConfig = DivergenceConfig()

  @classmethod
  def reference(cls) -> ProtocolConfig:
    """The reference code's values where they differ from the paper."""
    return cls(
      squeeze=SqueezeConfig(force_rule=ForceRule.REFERENCE),
      pickup=PickupConfig(success_rule=PickupSuccessRule.REFERENCE_STEPS),
    )
