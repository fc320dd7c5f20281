"""How the object moved on the platform while it settled, before any grasp.

Grasp poses live in the mesh frame and reach the world through a translation only, so an object
that rolls or topples while it settles (a cylinder on an edge of its facets, a capsule on its
rounded end) is grasped somewhere its poses were not sampled. These pure functions of node
positions measure that motion (tools/settle_motion.py prints it per object and modulus), and
`refusal` says when it is too much to grasp from (SettleConfig's bounds).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from mjdefgrasp.metrics.deformation import best_rigid_transform
from mjdefgrasp.protocol.config import SettleConfig


@dataclasses.dataclass(frozen=True, kw_only=True)
class SettleMotion:
  """How the object moved from where it was placed to where it settled.

  time: simulated settling time [s]; turn: rotation angle of the best rigid fit from the placed to
  the settled nodes [rad]; slide: horizontal displacement of the node centroid [m]; speed: largest
  node speed over the last step [m/s].
  """

  time: float
  turn: float
  slide: float
  speed: float


def node_speed(previous: np.ndarray, current: np.ndarray, timestep: float) -> float:
  """Largest node speed over one step [m/s]; previous, current: node positions [m], shape (n, 3)."""
  return float(np.linalg.norm(current - previous, axis=-1).max() / timestep)


def settle_motion(placed: np.ndarray, settled: np.ndarray, *, time: float, speed: float) -> SettleMotion:
  """placed, settled: node positions, world [m], shape (n, 3); time [s]; speed [m/s]."""
  if not np.isfinite(settled).all():
    return SettleMotion(time=float(time), turn=math.nan, slide=math.nan, speed=math.nan)
  rotation, _ = best_rigid_transform(placed, settled)
  cosine = np.clip(0.5 * (np.trace(rotation) - 1.0), -1.0, 1.0)
  centroid_shift = settled.mean(axis=0) - placed.mean(axis=0)
  return SettleMotion(
    time=float(time), turn=float(np.arccos(cosine)), slide=float(np.hypot(*centroid_shift[:2])), speed=float(speed)
  )


def refusal(motion: SettleMotion, config: SettleConfig) -> str | None:
  """Why no grasp may start from this settle, as the end of a sentence about the object; None
  when one may. A diverged settle (NaN) is not refused here: each grasp from it fails as diverged."""
  if motion.turn > config.max_turn or motion.slide > config.max_slide:
    return (
      f"turned {math.degrees(motion.turn):.1f} deg and slid {1e3 * motion.slide:.1f} mm on the platform while it settled"
      f" (limits {math.degrees(config.max_turn):g} deg, {1e3 * config.max_slide:g} mm: protocol.settle.max_turn,"
      " max_slide), so grasps sampled on the mesh as given would not fit it; give the mesh in a pose it rests in"
    )
  if motion.speed > config.max_speed:
    return (
      f"still moves at {motion.speed:.3f} m/s after {motion.time:.2f} s on the platform"
      f" (limit {config.max_speed:g} m/s by {config.max_time:g} s: protocol.settle.max_speed, max_time)"
    )
  return None
