"""Convex filleted box (the finger pad): vertices and outward-oriented triangles, and an OBJ writer."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy import spatial

from mjdefgrasp.errors import InputError

# Facets per quarter circle of each fillet: 4 keeps the chordal error below 2 % of the radius
# (1 − cos(π/16), 0.03 mm at 1.5 mm) with a 200-vertex hull, cheap for flex–mesh collision.
FILLET_SEGMENTS = 4


def filleted_box(
  half_size: np.ndarray, fillet: float, *, segments: int = FILLET_SEGMENTS
) -> tuple[np.ndarray, np.ndarray]:
  """Returns (vertices (n, 3) [m], faces (f, 3) int) of a box with all edges rounded.

  The solid is the Minkowski sum of a box of half extents `half_size − fillet` with a sphere of
  radius `fillet`, centred on the origin, axes aligned with the box. Faces wind counter-clockwise
  seen from outside.
  """
  half_size = np.asarray(half_size, dtype=float)
  if half_size.shape != (3,) or np.any(half_size <= 0):
    raise InputError(f"pad half size must be three positive lengths, got {half_size.tolist()}")
  if not 0.0 < fillet <= half_size.min():
    raise InputError(f"pad fillet {fillet:g} m must be in (0, {half_size.min():g}] m")
  core = half_size - fillet
  # Unit vectors of one octant of the sphere, on a latitude/longitude grid.
  angles = np.linspace(0.0, 0.5 * np.pi, segments + 1)
  polar, azimuth = np.meshgrid(angles, angles, indexing="ij")
  octant = np.stack(
    [np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)], axis=-1
  ).reshape(-1, 3)
  points = []
  for signs in np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, -1).T:
    points.append(signs * (core + fillet * octant))
  points = np.unique(np.round(np.concatenate(points), 12), axis=0)
  hull = spatial.ConvexHull(points)
  vertices = hull.points[hull.vertices]
  remap = np.full(len(hull.points), -1)
  remap[hull.vertices] = np.arange(len(hull.vertices))
  faces = remap[hull.simplices]
  # Qhull does not orient simplices: flip those whose normal points inwards.
  a, b, c = (vertices[faces[:, k]] for k in range(3))
  normal = np.cross(b - a, c - a)
  inward = np.einsum("ij,ij->i", normal, a + b + c) < 0
  faces[inward] = faces[inward][:, ::-1]
  return vertices, faces


def write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray, *, header: str) -> None:
  lines = [f"# {line}" for line in header.splitlines()]
  lines += [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in vertices]
  lines += [f"f {i + 1} {j + 1} {k + 1}" for i, j, k in faces]
  Path(path).write_text("\n".join(lines) + "\n")
