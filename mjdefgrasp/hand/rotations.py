"""Quaternion helpers (w, x, y, z, MuJoCo's order) and the 3-vector cross product, vectorized over
leading axes.

The per-step controllers call these on arrays of one or a few rows, where NumPy's generic helpers
(np.cross, np.moveaxis) cost more than the arithmetic; components are read by indexing instead.
The arithmetic, and so every result, is the same as theirs to the bit.
"""

from __future__ import annotations

import numpy as np

_SMALL_ANGLE = 1e-12  # below this |rotation vector| [rad] the series limits are used


def mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
  """Hamilton product a ⊗ b, shapes (..., 4)."""
  a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
  aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
  bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
  return np.stack([
    aw * bw - ax * bx - ay * by - az * bz,
    aw * bx + ax * bw + ay * bz - az * by,
    aw * by - ax * bz + ay * bw + az * bx,
    aw * bz + ax * by - ay * bx + az * bw,
  ], axis=-1)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
  """a × b for shapes (..., 3) that broadcast, as np.cross computes it."""
  a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
  ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
  bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
  return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=-1)


def conj(q: np.ndarray) -> np.ndarray:
  return np.asarray(q, dtype=float) * np.array([1.0, -1.0, -1.0, -1.0])


def normalize(q: np.ndarray) -> np.ndarray:
  q = np.asarray(q, dtype=float)
  return q / np.linalg.norm(q, axis=-1, keepdims=True)


def to_matrix(q: np.ndarray) -> np.ndarray:
  """Rotation matrices (..., 3, 3) of unit quaternions (..., 4)."""
  q = normalize(q)
  w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
  return np.stack([
    np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
    np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
    np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
  ], -2)


def from_rotvec(v: np.ndarray) -> np.ndarray:
  """Unit quaternions (..., 4) of rotation vectors (..., 3) [rad]."""
  v = np.asarray(v, dtype=float)
  angle = np.linalg.norm(v, axis=-1, keepdims=True)
  half = 0.5 * angle
  # sin(θ/2)/θ → 1/2 as θ → 0.
  scale = np.where(angle > _SMALL_ANGLE, np.sin(half) / np.maximum(angle, _SMALL_ANGLE), 0.5)
  return np.concatenate([np.cos(half), scale * v], axis=-1)


def to_rotvec(q: np.ndarray) -> np.ndarray:
  """Rotation vectors (..., 3) [rad], |v| ≤ π, of quaternions (..., 4) (the shorter way round)."""
  q = normalize(q)
  q = np.where(q[..., :1] < 0, -q, q)  # q and −q are the same rotation; take w ≥ 0
  xyz = q[..., 1:]
  s = np.linalg.norm(xyz, axis=-1, keepdims=True)
  angle = 2.0 * np.arctan2(s, q[..., :1])
  scale = np.where(s > _SMALL_ANGLE, angle / np.maximum(s, _SMALL_ANGLE), 2.0)
  return scale * xyz


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
  """R(q) v for (..., 4) and (..., 3)."""
  return np.einsum("...ij,...j->...i", to_matrix(q), v)
