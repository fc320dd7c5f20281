"""Deformation with rigid motion removed (Kabsch, uniform weights, reflection-safe)."""

from __future__ import annotations

import numpy as np


def best_rigid_transform(reference: np.ndarray, current: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """Rotation R and translation t minimising Σ‖R x_ref + t − x_cur‖².

  reference, current: node positions [m], shape (..., n, 3). Returns R (..., 3, 3) with det R = +1
  (a reflection is never a rigid motion) and t (..., 3) [m].
  """
  ref_centre = reference.mean(axis=-2, keepdims=True)
  cur_centre = current.mean(axis=-2, keepdims=True)
  covariance = np.swapaxes(current - cur_centre, -1, -2) @ (reference - ref_centre)
  u, _, vt = np.linalg.svd(covariance)
  d = np.sign(np.linalg.det(u @ vt))
  d = np.where(d == 0, 1.0, d)
  correction = np.ones(u.shape[:-1])
  correction[..., -1] = d
  rotation = (u * correction[..., None, :]) @ vt
  translation = cur_centre[..., 0, :] - np.einsum("...ij,...j->...i", rotation, ref_centre[..., 0, :])
  return rotation, translation


def deformation_field(reference: np.ndarray, current: np.ndarray) -> np.ndarray:
  """Node displacements from reference to current after removing the best rigid motion [m], shape (..., n, 3)."""
  rotation, translation = best_rigid_transform(reference, current)
  aligned = np.einsum("...ij,...nj->...ni", rotation, reference) + translation[..., None, :]
  return current - aligned


def max_deformation(reference: np.ndarray, current: np.ndarray) -> np.ndarray:
  """The deformation metric: largest node displacement norm after rigid alignment [m], shape (...)."""
  return np.linalg.norm(deformation_field(reference, current), axis=-1).max(axis=-1)


def spread(positions: np.ndarray) -> np.ndarray:
  """Largest distance of a node from the nodes' centroid [m], shape (...); positions: [m],
  shape (..., n, 3). Rigid motion leaves it unchanged (the dynamic tests' runaway measure)."""
  centred = positions - positions.mean(axis=-2, keepdims=True)
  return np.linalg.norm(centred, axis=-1).max(axis=-1)
