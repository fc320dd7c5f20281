"""Which grasps have any of the object between their fingers, checked before simulating.

A grasp file in another frame or other units than the object's mesh (millimetres, a world frame)
closes every finger on nothing; caught here it is one line of error instead of a dataset of
no_contact rows. The region is the box the pads sweep from fully open to closed (hand frame,
mjdefgrasp/hand/geometry.py: +x closing, +z approach), grown by a margin; the object is there if
a point of its surface is, or if the box's centre lies inside it (a box inside a large object).
"""

from __future__ import annotations

import numpy as np
import trimesh

from mjdefgrasp.grasps.rotation import quat_to_matrix
from mjdefgrasp.hand.geometry import FRANKA, HandGeometry

# Surface points tested per object: about one per 1.5 mm² on a 10 cm object, so a surface that
# crosses the pads' box by more than the margin below leaves points in it.
SURFACE_POINTS = 20_000
# Grows the swept pad box on every side [m]: a grasp that only grazes the object is left to the
# simulation to classify, never refused.
MARGIN = 0.002
# Poses × points per temporary array.
_CHUNK_ENTRIES = 4_000_000


def grip_box(geometry: HandGeometry = FRANKA, *, margin: float = MARGIN) -> tuple[np.ndarray, np.ndarray]:
  """The box the pads sweep, grown by margin [m]: (centre, half extents), hand frame [m], shape (3,) each."""
  g = geometry
  lo = np.array([-g.max_travel, -0.5 * g.pad_width, g.distal_edge_z - g.pad_length]) - margin
  hi = np.array([g.max_travel, 0.5 * g.pad_width, g.distal_edge_z]) + margin
  return 0.5 * (lo + hi), 0.5 * (hi - lo)


def surface_points(surface: trimesh.Trimesh, *, count: int = SURFACE_POINTS, seed: int = 0) -> np.ndarray:
  """The surface's vertices and `count` area-weighted samples of it [m], shape (nv + count, 3)."""
  rng = np.random.default_rng(seed)
  triangles = np.asarray(surface.triangles, dtype=np.float64)
  area = np.asarray(surface.area_faces, dtype=np.float64)
  faces = rng.choice(len(triangles), size=count, p=area / area.sum())
  u, v = rng.random((2, count))
  flip = u + v > 1.0  # reflected into the triangle: uniform over it
  u, v = np.where(flip, 1.0 - u, u), np.where(flip, 1.0 - v, v)
  t = triangles[faces]
  samples = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
  return np.concatenate([np.asarray(surface.vertices, dtype=np.float64), samples])


def misses(poses: np.ndarray, surface: trimesh.Trimesh, *, geometry: HandGeometry = FRANKA,
           margin: float = MARGIN) -> np.ndarray:
  """Whether each grasp has no part of the object between its fingers.

  poses: [px, py, pz, qw, qx, qy, qz] in the mesh frame [m], shape (n, 7); surface: the object's
  closed surface, mesh frame [m]. Returns shape (n,), bool.
  """
  poses = np.asarray(poses, dtype=np.float64).reshape(-1, 7)
  rot = quat_to_matrix(poses[:, 3:])  # columns: hand axes in the mesh frame
  centre, half = grip_box(geometry, margin=margin)
  points = surface_points(surface)
  found = np.zeros(len(poses), dtype=bool)
  step = max(1, _CHUNK_ENTRIES // len(points))
  for start in range(0, len(poses), step):
    r, p = rot[start : start + step], poses[start : start + step, :3]
    local = np.einsum("nji,nkj->nki", r, points[None] - p[:, None]) - centre  # hand frame, box-centred
    found[start : start + step] = np.any(np.all(np.abs(local) <= half, axis=2), axis=1)
  unresolved = np.flatnonzero(~found)
  if len(unresolved):
    centres = poses[unresolved, :3] + np.einsum("nij,j->ni", rot[unresolved], centre)
    found[unresolved] = surface.contains(centres)
  return ~found
