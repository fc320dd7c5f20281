"""GraspSet, pose <-> transform helpers and the quaternion maths (checked against MuJoCo)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from mjdefgrasp.errors import InputError
from mjdefgrasp.grasps import rotation
from mjdefgrasp.grasps.pose import GraspSet, matrix_to_pose, pose_to_matrix, transform_poses


def _random_poses(rng: np.random.Generator, n: int) -> np.ndarray:
  return np.concatenate([rng.normal(size=(n, 3)) * 0.1, rng.normal(size=(n, 4))], axis=1)


def test_quat_to_matrix_matches_mujoco():
  rng = np.random.default_rng(0)
  quats = rotation.quat_canonical(rng.normal(size=(50, 4)))
  mats = rotation.quat_to_matrix(quats)
  for q, m in zip(quats, mats):
    ref = np.zeros(9)
    mujoco.mju_quat2Mat(ref, q)
    np.testing.assert_allclose(m, ref.reshape(3, 3), atol=1e-14)


def test_quat_multiply_matches_mujoco():
  rng = np.random.default_rng(1)
  a = rotation.quat_canonical(rng.normal(size=(20, 4)))
  b = rotation.quat_canonical(rng.normal(size=(20, 4)))
  got = rotation.quat_multiply(a, b)
  for qa, qb, q in zip(a, b, got):
    ref = np.zeros(4)
    mujoco.mju_mulQuat(ref, qa, qb)
    np.testing.assert_allclose(q, ref, atol=1e-14)


def test_matrix_to_quat_inverts_including_half_turns():
  rng = np.random.default_rng(2)
  quats = rotation.quat_canonical(rng.normal(size=(200, 4)))
  # Half-turns (qw = 0) and the identity exercise every branch of Shepperd's method.
  quats = np.concatenate([quats, np.eye(4)], axis=0)
  back = rotation.matrix_to_quat(rotation.quat_to_matrix(quats))
  np.testing.assert_allclose(back, rotation.quat_canonical(quats), atol=1e-12)
  assert np.all(back[:, 0] >= 0)


def test_grasp_set_canonicalises_and_is_read_only():
  poses = np.array([[0.1, 0.2, 0.3, -0.5, 0.5, 0.5, 0.5]])
  poses[0, 3:] *= 1.0005  # within the 1e-3 norm tolerance
  grasps = GraspSet(poses=poses)
  np.testing.assert_allclose(grasps.quats, [[0.5, -0.5, -0.5, -0.5]], atol=1e-12)
  with pytest.raises(ValueError):
    grasps.poses[0, 0] = 1.0


def test_pose_matrix_round_trip_and_axes():
  rng = np.random.default_rng(3)
  grasps = GraspSet(poses=rotation_normalised(_random_poses(rng, 30)))
  mats = grasps.transforms()
  np.testing.assert_allclose(matrix_to_pose(mats), grasps.poses, atol=1e-12)
  np.testing.assert_allclose(mats[:, :3, 0], grasps.closing_axis)
  np.testing.assert_allclose(mats[:, :3, 2], grasps.approach_axis)
  # Right-handed orthonormal frames: x × y = z.
  np.testing.assert_allclose(np.cross(grasps.closing_axis, grasps.width_axis), grasps.approach_axis,
                             atol=1e-12)
  np.testing.assert_allclose(pose_to_matrix(grasps.poses[0]), mats[0])


def rotation_normalised(poses: np.ndarray) -> np.ndarray:
  poses = poses.copy()
  poses[:, 3:] = rotation.quat_canonical(poses[:, 3:])
  return poses


def test_transformed_equals_matrix_product():
  rng = np.random.default_rng(4)
  poses = rotation_normalised(_random_poses(rng, 10))
  points = rng.normal(size=(10, 2, 3))
  grasps = GraspSet(poses=poses, contact_points=points, jaw_width=np.full(10, 0.03))
  t = np.array([0.3, -0.1, 0.05])
  q = rotation.quat_canonical(np.array([0.3, 0.1, -0.7, 0.2]))
  moved = grasps.transformed(translation=t, quat=q)
  obj = np.eye(4)
  obj[:3, :3] = rotation.quat_to_matrix(q)
  obj[:3, 3] = t
  np.testing.assert_allclose(moved.transforms(), obj @ grasps.transforms(), atol=1e-12)
  np.testing.assert_allclose(moved.contact_points, points @ obj[:3, :3].T + t, atol=1e-12)
  # The contact points keep their place in the hand frame.
  local = lambda g: np.einsum("nji,nkj->nki", g.rotations, g.contact_points - g.positions[:, None])
  np.testing.assert_allclose(local(moved), local(grasps), atol=1e-12)


def test_transform_poses_broadcasts_over_worlds():
  rng = np.random.default_rng(5)
  poses = rotation_normalised(_random_poses(rng, 6))
  t = rng.normal(size=(4, 1, 3))
  q = np.broadcast_to(np.array([1.0, 0, 0, 0]), (4, 1, 4))
  out = transform_poses(poses, translation=t, quat=q)
  assert out.shape == (4, 6, 7)
  np.testing.assert_allclose(out[..., :3], poses[None, :, :3] + t)
  np.testing.assert_allclose(out[..., 3:], np.broadcast_to(poses[:, 3:], (4, 6, 4)))


@pytest.mark.parametrize("poses, match", [
    (np.zeros((3, 6)), "shape"),
    (np.zeros((0, 7)), "empty"),
    (np.array([[0, 0, np.nan, 1, 0, 0, 0]]), "NaN"),
    (np.array([[0, 0, 0, 1.1, 0, 0, 0]]), "norm"),
    (np.array([[0, 0, 0, 0, 0, 0, 0]]), "norm"),
])
def test_grasp_set_rejects_bad_poses(poses, match):
  with pytest.raises(InputError, match=match):
    GraspSet(poses=poses)


def test_grasp_set_rejects_bad_metadata():
  with pytest.raises(InputError, match="contact_points"):
    GraspSet(poses=[[0, 0, 0, 1, 0, 0, 0]], contact_points=np.zeros((2, 2, 3)))
