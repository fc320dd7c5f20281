"""Grasp poses of the parallel-jaw hand in the object-mesh frame (DefGraspSim's convention).

A pose row is [px, py, pz, qw, qx, qy, qz]: the hand frame's origin (the palm, see
mjdefgrasp/hand/geometry.py) and orientation in the mesh frame; the hand's +z is the approach
axis, +x the closing axis and +y the finger-width axis.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mjdefgrasp.errors import InputError
from mjdefgrasp.grasps import rotation

POSE_COLUMNS: tuple[str, ...] = ("px", "py", "pz", "qw", "qx", "qy", "qz")
# A quaternion whose norm is this close to 1 is normalised; further off it is rejected as a typo.
QUAT_NORM_TOLERANCE = 1e-3


@dataclasses.dataclass(frozen=True, kw_only=True)
class GraspSet:
  """N grasp poses, optionally with what the sampler knew about each.

  Attributes:
    poses: [px, py, pz, qw, qx, qy, qz] per grasp, position [m] and unit quaternion (qw >= 0),
      shape (N, 7), float64, N >= 1.
    contact_points: the two expected contact points [m] in the mesh frame, shape (N, 2, 3);
      index 0 is on the hand's -x side, index 1 on the +x side. None when unknown (loaded files).
    jaw_width: distance between the two contact points, the jaw opening the grasp needs [m],
      shape (N,). None when unknown.

  Construction validates shapes and finiteness, normalises quaternions within
  QUAT_NORM_TOLERANCE of unit norm, makes qw >= 0 and stores read-only arrays.
  """

  poses: np.ndarray
  contact_points: np.ndarray | None = None
  jaw_width: np.ndarray | None = None

  def __post_init__(self):
    poses = np.array(self.poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 7:
      raise InputError(f"grasp poses must have shape (N, 7), got {poses.shape}")
    if poses.shape[0] < 1:
      raise InputError("grasp poses are empty; at least one grasp is needed")
    bad = ~np.isfinite(poses).all(axis=1)
    if np.any(bad):
      raise InputError(f"grasp poses contain NaN or infinite values (first bad row {int(np.argmax(bad))})")
    norm = np.linalg.norm(poses[:, 3:], axis=1)
    off = np.abs(norm - 1.0) > QUAT_NORM_TOLERANCE
    if np.any(off):
      row = int(np.argmax(off))
      raise InputError(f"grasp quaternion in row {row} has norm {norm[row]:.6g}, not 1 "
                       f"(within {QUAT_NORM_TOLERANCE:g})")
    poses[:, 3:] = rotation.quat_canonical(poses[:, 3:])
    poses.setflags(write=False)
    object.__setattr__(self, "poses", poses)
    n = poses.shape[0]
    for name, tail in (("contact_points", (2, 3)), ("jaw_width", ())):
      value = getattr(self, name)
      if value is None:
        continue
      value = np.array(value, dtype=np.float64)
      if value.shape != (n,) + tail:
        raise InputError(f"grasp {name} must have shape {(n,) + tail}, got {value.shape}")
      if not np.isfinite(value).all():
        raise InputError(f"grasp {name} contain NaN or infinite values")
      value.setflags(write=False)
      object.__setattr__(self, name, value)

  def __len__(self) -> int:
    return self.poses.shape[0]

  @property
  def positions(self) -> np.ndarray:
    """Palm origins [m], shape (N, 3)."""
    return self.poses[:, :3]

  @property
  def quats(self) -> np.ndarray:
    """Orientations, w-first unit quaternions, shape (N, 4)."""
    return self.poses[:, 3:]

  @property
  def rotations(self) -> np.ndarray:
    """Rotation matrices, columns = hand x, y, z axes in the mesh frame, shape (N, 3, 3)."""
    return rotation.quat_to_matrix(self.quats)

  @property
  def closing_axis(self) -> np.ndarray:
    """Hand +x in the mesh frame, shape (N, 3)."""
    return self.rotations[:, :, 0]

  @property
  def width_axis(self) -> np.ndarray:
    """Hand +y in the mesh frame, shape (N, 3)."""
    return self.rotations[:, :, 1]

  @property
  def approach_axis(self) -> np.ndarray:
    """Hand +z in the mesh frame, shape (N, 3)."""
    return self.rotations[:, :, 2]

  def transforms(self) -> np.ndarray:
    """Homogeneous hand-to-mesh transforms, shape (N, 4, 4)."""
    return pose_to_matrix(self.poses)

  def subset(self, index: np.ndarray | slice) -> GraspSet:
    """The grasps at `index` (integer array, boolean mask or slice), metadata kept."""
    return GraspSet(
        poses=self.poses[index],
        contact_points=None if self.contact_points is None else self.contact_points[index],
        jaw_width=None if self.jaw_width is None else self.jaw_width[index],
    )

  def transformed(self, *, translation: np.ndarray, quat: np.ndarray = (1.0, 0.0, 0.0, 0.0)) -> GraspSet:
    """The same grasps after moving the object by (translation [m], quat w-first).

    The simulation places the mesh frame at `translation`, rotated by `quat`, in the world (e.g.
    resting on the platform); grasp poses are rigidly attached to the object, so they move with it.
    """
    quat = np.asarray(quat, dtype=np.float64)
    poses = transform_poses(self.poses, translation=translation, quat=quat)
    points = None
    if self.contact_points is not None:
      rot = rotation.quat_to_matrix(rotation.quat_canonical(quat))
      points = self.contact_points @ rot.T + np.asarray(translation, dtype=np.float64)
    return GraspSet(poses=poses, contact_points=points, jaw_width=self.jaw_width)


def pose_to_matrix(poses: np.ndarray) -> np.ndarray:
  """Homogeneous transforms (..., 4, 4) of pose rows (..., 7)."""
  poses = np.asarray(poses, dtype=np.float64)
  out = np.zeros(poses.shape[:-1] + (4, 4))
  out[..., :3, :3] = rotation.quat_to_matrix(rotation.quat_canonical(poses[..., 3:]))
  out[..., :3, 3] = poses[..., :3]
  out[..., 3, 3] = 1.0
  return out


def matrix_to_pose(transforms: np.ndarray) -> np.ndarray:
  """Pose rows (..., 7), qw >= 0, of homogeneous rigid transforms (..., 4, 4)."""
  transforms = np.asarray(transforms, dtype=np.float64)
  quat = rotation.matrix_to_quat(transforms[..., :3, :3])
  return np.concatenate([transforms[..., :3, 3], quat], axis=-1)


def transform_poses(poses: np.ndarray, *, translation: np.ndarray, quat: np.ndarray) -> np.ndarray:
  """Pose rows (..., 7) re-expressed after the rigid motion (translation (..., 3), quat (..., 4)).

  Broadcasts, so a (nworld, 1, 3) translation moves the same N grasps to each world's object:
  p' = R p + t, q' = q_obj ⊗ q.
  """
  poses = np.asarray(poses, dtype=np.float64)
  translation = np.asarray(translation, dtype=np.float64)
  quat = rotation.quat_canonical(np.asarray(quat, dtype=np.float64))
  rot = rotation.quat_to_matrix(quat)
  pos = np.einsum("...ij,...j->...i", rot, poses[..., :3]) + translation
  q = rotation.quat_canonical(rotation.quat_multiply(quat, poses[..., 3:]))
  lead = np.broadcast_shapes(pos.shape[:-1], q.shape[:-1])
  return np.concatenate([np.broadcast_to(pos, lead + (3,)), np.broadcast_to(q, lead + (4,))], axis=-1)
