"""How the object moved on the platform while it settled, before any grasp.

Grasp poses live in the mesh frame and reach the world through a translation only, so an object
that rolls or topples while it settles (a cylinder on an edge of its facets, a capsule on its
rounded end) is grasped somewhere its poses were not sampled. These pure functions of node
positions measure that motion (tools/settle_motion.py prints it per object and modulus).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from mjdefgrasp.metrics.deformation import best_rigid_transform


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
