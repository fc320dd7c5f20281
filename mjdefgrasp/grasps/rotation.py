"""Unit-quaternion maths, w-first as MuJoCo ([qw, qx, qy, qz]), vectorized over leading axes."""

from __future__ import annotations

import numpy as np

# Below this norm a quaternion or axis is treated as degenerate.
_TINY = 1e-12


def quat_canonical(quat: np.ndarray) -> np.ndarray:
  """Normalised copy of quat (..., 4) with qw >= 0 (q and -q are the same rotation)."""
  quat = np.asarray(quat, dtype=np.float64)
  quat = quat / np.linalg.norm(quat, axis=-1, keepdims=True)
  # Pick the sign by qw, and by the first non-zero component when qw == 0, so the canonical
  # form is unique even for half-turns.
  sign = np.sign(quat[..., 0])
  for k in (1, 2, 3):
    sign = np.where(sign == 0, np.sign(quat[..., k]), sign)
  return quat * np.where(sign == 0, 1.0, sign)[..., None]


def quat_to_matrix(quat: np.ndarray) -> np.ndarray:
  """Rotation matrices (..., 3, 3) of unit quaternions (..., 4); columns are the frame's axes."""
  q = np.asarray(quat, dtype=np.float64)
  w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
  m = np.empty(q.shape[:-1] + (3, 3))
  m[..., 0, 0] = 1 - 2 * (y * y + z * z)
  m[..., 0, 1] = 2 * (x * y - w * z)
  m[..., 0, 2] = 2 * (x * z + w * y)
  m[..., 1, 0] = 2 * (x * y + w * z)
  m[..., 1, 1] = 1 - 2 * (x * x + z * z)
  m[..., 1, 2] = 2 * (y * z - w * x)
  m[..., 2, 0] = 2 * (x * z - w * y)
  m[..., 2, 1] = 2 * (y * z + w * x)
  m[..., 2, 2] = 1 - 2 * (x * x + y * y)
  return m


def matrix_to_quat(mat: np.ndarray) -> np.ndarray:
  """Canonical unit quaternions (..., 4) of rotation matrices (..., 3, 3) (Shepperd's method)."""
  m = np.asarray(mat, dtype=np.float64)
  shape = m.shape[:-2]
  m = m.reshape(-1, 3, 3)
  tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
  diag = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=-1)
  # Solve from the largest of the four candidate components, which is never small.
  case = np.argmax(diag, axis=-1)
  q = np.empty((m.shape[0], 4))
  for c in range(4):
    sel = case == c
    if not np.any(sel):
      continue
    s = m[sel]
    if c == 0:
      r = np.sqrt(1.0 + tr[sel]) * 2.0
      q[sel] = np.stack([0.25 * r, (s[:, 2, 1] - s[:, 1, 2]) / r, (s[:, 0, 2] - s[:, 2, 0]) / r,
                         (s[:, 1, 0] - s[:, 0, 1]) / r], axis=-1)
    else:
      i = c - 1
      j, k = (i + 1) % 3, (i + 2) % 3
      r = np.sqrt(np.maximum(1.0 + s[:, i, i] - s[:, j, j] - s[:, k, k], 0.0)) * 2.0
      out = np.empty((s.shape[0], 4))
      out[:, 0] = (s[:, k, j] - s[:, j, k]) / r
      out[:, 1 + i] = 0.25 * r
      out[:, 1 + j] = (s[:, j, i] + s[:, i, j]) / r
      out[:, 1 + k] = (s[:, k, i] + s[:, i, k]) / r
      q[sel] = out
  return quat_canonical(q).reshape(shape + (4,))


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
  """Hamilton product a ⊗ b (..., 4): the rotation b followed by a."""
  a = np.asarray(a, dtype=np.float64)
  b = np.asarray(b, dtype=np.float64)
  aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
  bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
  return np.stack([
      aw * bw - ax * bx - ay * by - az * bz,
      aw * bx + ax * bw + ay * bz - az * by,
      aw * by - ax * bz + ay * bw + az * bx,
      aw * bz + ax * by - ay * bx + az * bw,
  ], axis=-1)


def frame_from_axes(x_axis: np.ndarray, z_axis: np.ndarray) -> np.ndarray:
  """Right-handed rotation matrices (..., 3, 3) with columns x, y = z × x, z.

  x_axis and z_axis (..., 3) must be unit and orthogonal (the sampler builds them so).
  """
  x_axis = np.asarray(x_axis, dtype=np.float64)
  z_axis = np.asarray(z_axis, dtype=np.float64)
  y_axis = np.cross(z_axis, x_axis)
  return np.stack([x_axis, y_axis, z_axis], axis=-1)


def orthonormal_basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """Two unit vectors (..., 3) u, v with (axis, u, v) orthonormal, for unit axis (..., 3)."""
  axis = np.asarray(axis, dtype=np.float64)
  # Cross with the world axis least aligned with `axis`, which is never near-parallel.
  least = np.argmin(np.abs(axis), axis=-1)
  helper = np.eye(3)[least]
  u = np.cross(axis, helper)
  u /= np.maximum(np.linalg.norm(u, axis=-1, keepdims=True), _TINY)
  v = np.cross(axis, u)
  return u, v
