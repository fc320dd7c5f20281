"""Exact oriented-box vs convex-polytope intersection (separating axis theorem), in numpy.

Two convex polytopes are disjoint iff some axis separates them, and it suffices to try the face
normals of each and the cross products of an edge of one with an edge of the other. For a box the
edge directions are its three axes. Trying every polytope edge against every vertex would cost
O(edges × vertices) per box; instead an edge-edge axis is only tried when it lies on the polytope
edge's arc of the Gauss map (between the normals of the edge's two faces). Exactly those axes can
be faces of the Minkowski difference, and for them the polytope's support is attained at the edge
itself, so each costs O(1). Extra axes could never report a false separation, and none of the
needed ones are skipped, so the test is exact up to round-off.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import ConvexHull, QhullError

# Adjacent hull triangles whose normals agree this closely are coplanar (a triangulation
# diagonal, not a real edge).
_COPLANAR_COS = 1.0 - 1e-12
# Entries per temporary array in the batched test (bounds memory to a few tens of MB).
_CHUNK_ENTRIES = 2_000_000


@dataclasses.dataclass(frozen=True, kw_only=True)
class ConvexPolytope:
  """A convex polytope prepared for box tests (all lengths in the mesh frame [m]).

  Attributes:
    vertices: hull vertices, shape (nv, 3).
    face_normals: outward unit normals, shape (nf, 3).
    face_offsets: max over vertices of normal · vertex, shape (nf,).
    edge_points: one endpoint per real edge, shape (ne, 3).
    edge_dirs: unit edge directions, shape (ne, 3).
    edge_normals: the outward normals of the two faces meeting at each edge, shape (ne, 2, 3).
    centre: centre of the bounding sphere, shape (3,).
    radius: bounding-sphere radius [m].
  """

  vertices: np.ndarray
  face_normals: np.ndarray
  face_offsets: np.ndarray
  edge_points: np.ndarray
  edge_dirs: np.ndarray
  edge_normals: np.ndarray
  centre: np.ndarray
  radius: float

  @classmethod
  def from_points(cls, points: np.ndarray) -> ConvexPolytope:
    """The convex hull of points (n, 3), n >= 4 and not coplanar."""
    points = np.asarray(points, dtype=np.float64)
    try:
      hull = ConvexHull(points)
    except QhullError:
      # Flat or nearly flat parts (thin coacd slivers): joggling gives a hull that differs from
      # the points by round-off only, which the clearance margins dwarf.
      hull = ConvexHull(points, qhull_options="QJ")
    normals = hull.equations[:, :3]
    normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    vertices = points[hull.vertices]
    offsets = np.max(normals @ vertices.T, axis=1)
    # neighbors[i, j] is the facet across the edge opposite vertex j of simplex i.
    simplices = hull.simplices
    edges_a, edges_b, faces_a, faces_b = [], [], [], []
    for j in range(3):
      nb = hull.neighbors[:, j]
      keep = np.arange(len(simplices)) < nb
      others = [k for k in range(3) if k != j]
      edges_a.append(simplices[keep, others[0]])
      edges_b.append(simplices[keep, others[1]])
      faces_a.append(np.nonzero(keep)[0])
      faces_b.append(nb[keep])
    edges_a, edges_b = np.concatenate(edges_a), np.concatenate(edges_b)
    faces_a, faces_b = np.concatenate(faces_a), np.concatenate(faces_b)
    n1, n2 = normals[faces_a], normals[faces_b]
    real = np.einsum("ij,ij->i", n1, n2) < _COPLANAR_COS
    p0, p1 = points[edges_a[real]], points[edges_b[real]]
    dirs = p1 - p0
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    centre = 0.5 * (lo + hi)
    radius = float(np.max(np.linalg.norm(vertices - centre, axis=1)))
    return cls(vertices=vertices, face_normals=normals, face_offsets=offsets, edge_points=p0,
               edge_dirs=dirs, edge_normals=np.stack([n1[real], n2[real]], axis=1), centre=centre,
               radius=radius)


def boxes_intersect(polytope: ConvexPolytope, centres: np.ndarray, axes: np.ndarray,
                    half_sizes: np.ndarray) -> np.ndarray:
  """Whether each oriented box overlaps the polytope (touching counts as overlap).

  Args:
    polytope: the convex part.
    centres: box centres [m], shape (B, 3).
    axes: box orientations, columns = box axes in the polytope's frame, shape (B, 3, 3).
    half_sizes: half extents along the box axes [m], shape (B, 3).

  Returns:
    bool array, shape (B,).
  """
  centres = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
  axes = np.asarray(axes, dtype=np.float64).reshape(-1, 3, 3)
  half_sizes = np.asarray(half_sizes, dtype=np.float64).reshape(-1, 3)
  out = np.zeros(len(centres), dtype=bool)
  # Broad phase: bounding spheres.
  reach = polytope.radius + np.linalg.norm(half_sizes, axis=1)
  near = np.nonzero(np.linalg.norm(centres - polytope.centre, axis=1) <= reach)[0]
  width = max(len(polytope.vertices), len(polytope.face_normals), len(polytope.edge_dirs), 1)
  chunk = max(1, _CHUNK_ENTRIES // width)
  for start in range(0, len(near), chunk):
    idx = near[start:start + chunk]
    out[idx] = ~_separated(polytope, centres[idx], axes[idx], half_sizes[idx])
  return out


def _separated(poly: ConvexPolytope, c: np.ndarray, rot: np.ndarray, h: np.ndarray) -> np.ndarray:
  # Box frame: x' = R^T (x - c), the box is [-h, h]. Row vectors: x' = (x - c) @ R.
  c_local = np.einsum("bi,bik->bk", c, rot)[:, None]
  verts = poly.vertices @ rot - c_local
  sep = np.any((verts.max(axis=1) < -h) | (verts.min(axis=1) > h), axis=1)

  # Face normals of the polytope: its support along n_f is face_offsets[f].
  rest = np.nonzero(~sep)[0]
  if len(rest):
    r, cr, hr = rot[rest], c[rest], h[rest]
    radius = np.abs(poly.face_normals @ r) @ hr[:, :, None]
    offsets = poly.face_offsets[None] - cr @ poly.face_normals.T
    sep[rest] = np.any(offsets < -radius[..., 0], axis=1)

  # Edge-edge axes L_k = a_k × E on the edge's Gauss arc; with rotations preserving dot and
  # cross products every term below is a matrix product with precomputed per-edge vectors.
  rest = np.nonzero(~sep)[0]
  if len(rest) and len(poly.edge_dirs):
    r, cr, hr = rot[rest], c[rest], h[rest]
    e = poly.edge_dirs
    n1, n2 = poly.edge_normals[:, 0], poly.edge_normals[:, 1]
    g = np.einsum("ei,ei->e", n1, n2)[None, :, None]
    a = np.cross(e, n1) @ r  # [b, e, k] = L_k · n1
    b = np.cross(e, n2) @ r
    sign = np.sign(a + b)
    on_arc = (sign * (a - g * b) > 0) & (sign * (b - g * a) > 0)
    # L_k · (P - c) = a_k · (E × P) - E · (c × a_k).
    c_cross_a = np.cross(cr[:, :, None], r, axis=1)  # [b, :, k] = c × a_k
    poly_max = sign * (np.cross(e, poly.edge_points) @ r - e @ c_cross_a)
    # |L_k · a_m| = |E · a_l| for {k, m, l} = {0, 1, 2}: box support h_m |e_l| + h_l |e_m|.
    hmat = np.zeros((len(rest), 3, 3))
    hmat[:, 1, 0], hmat[:, 2, 0] = hr[:, 2], hr[:, 1]
    hmat[:, 0, 1], hmat[:, 2, 1] = hr[:, 2], hr[:, 0]
    hmat[:, 0, 2], hmat[:, 1, 2] = hr[:, 1], hr[:, 0]
    box_min = -(np.abs(e @ r) @ hmat)
    sep[rest] = np.any(on_arc & (poly_max < box_min), axis=(1, 2))
  return sep
