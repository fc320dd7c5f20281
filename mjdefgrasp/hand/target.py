"""HandTarget: where the hand should be at one instant, with velocity and acceleration."""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True, kw_only=True)
class HandTarget:
  """Desired motion of the hand frame (origin at the palm), world frame, per world.

  position: origin position [m], shape (nworld, 3).
  quat: orientation quaternion (w, x, y, z), shape (nworld, 4).
  linear_velocity: origin velocity [m/s], shape (nworld, 3).
  angular_velocity: [rad/s], shape (nworld, 3).
  linear_acceleration: origin acceleration [m/s²], shape (nworld, 3).
  angular_acceleration: [rad/s²], shape (nworld, 3).
  """

  position: np.ndarray
  quat: np.ndarray
  linear_velocity: np.ndarray
  angular_velocity: np.ndarray
  linear_acceleration: np.ndarray
  angular_acceleration: np.ndarray

  @property
  def pose(self) -> np.ndarray:
    """[px py pz qw qx qy qz], shape (nworld, 7)."""
    return np.concatenate([self.position, self.quat], axis=-1)


def hold(pose: np.ndarray) -> HandTarget:
  """Stay at `pose` (nworld, 7) at rest."""
  pose = np.atleast_2d(np.asarray(pose, dtype=float))
  zero = np.zeros_like(pose[:, :3])
  return HandTarget(
    position=pose[:, :3].copy(), quat=pose[:, 3:].copy(), linear_velocity=zero,
    angular_velocity=zero, linear_acceleration=zero, angular_acceleration=zero,
  )
