"""The tetrahedral mesh every later stage consumes."""

from __future__ import annotations

import dataclasses
import functools
import itertools

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph


@dataclasses.dataclass(frozen=True, eq=False)
class TetMesh:
  """A volumetric mesh with positively oriented tetrahedra.

  Attributes:
    nodes: node positions [m], shape (n, 3), float64.
    tets: node indices of each element, shape (T, 4), int64; every element has
      det[x1 − x0, x2 − x0, x3 − x0] > 0 (the orientation MuJoCo's flex expects).
  """

  nodes: np.ndarray
  tets: np.ndarray

  def __post_init__(self):
    nodes = np.ascontiguousarray(self.nodes, dtype=np.float64)
    tets = np.ascontiguousarray(self.tets, dtype=np.int64)
    if nodes.ndim != 2 or nodes.shape[1] != 3:
      raise ValueError(f"nodes must have shape (n, 3), got {nodes.shape}")
    if tets.ndim != 2 or tets.shape[1] != 4:
      raise ValueError(f"tets must have shape (T, 4), got {tets.shape}")
    nodes.setflags(write=False)
    tets.setflags(write=False)
    object.__setattr__(self, "nodes", nodes)
    object.__setattr__(self, "tets", tets)

  @property
  def num_nodes(self) -> int:
    return self.nodes.shape[0]

  @property
  def num_elements(self) -> int:
    return self.tets.shape[0]

  @functools.cached_property
  def signed_volumes(self) -> np.ndarray:
    """Signed element volumes [m³], shape (T,)."""
    return signed_volumes(self.nodes, self.tets)

  @property
  def volume(self) -> float:
    """Total volume [m³]."""
    return float(self.signed_volumes.sum())

  @functools.cached_property
  def boundary_faces(self) -> np.ndarray:
    """Triangles on the boundary, outward-facing, shape (F, 3)."""
    return boundary_faces(self.tets)

  @property
  def num_bodies(self) -> int:
    """Pieces of the mesh that share no node: each moves apart from the others in the FEM."""
    edges = self.tets[:, [0, 0, 0, 1, 1, 2]].ravel(), self.tets[:, [1, 2, 3, 2, 3, 3]].ravel()
    graph = scipy.sparse.coo_array((np.ones(len(edges[0]), dtype=np.int8), edges), shape=(self.num_nodes,) * 2)
    bodies, _ = scipy.sparse.csgraph.connected_components(graph, directed=False)
    return int(bodies)

  def lumped_node_volumes(self) -> np.ndarray:
    """Each node's share of the volume (a quarter of each incident element) [m³], shape (n,)."""
    share = np.zeros(self.num_nodes)
    np.add.at(share, self.tets.ravel(), np.repeat(np.abs(self.signed_volumes) / 4.0, 4))
    return share

  def transformed(self, *, scale: float = 1.0, offset=(0.0, 0.0, 0.0)) -> TetMesh:
    return TetMesh(self.nodes * scale + np.asarray(offset, dtype=np.float64), self.tets)


def signed_volumes(nodes: np.ndarray, tets: np.ndarray) -> np.ndarray:
  """Signed volumes det[x1 − x0, x2 − x0, x3 − x0] / 6 [m³], shape (T,)."""
  x = nodes[tets]
  return np.einsum("ij,ij->i", np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), x[:, 3] - x[:, 0]) / 6.0


def oriented(nodes: np.ndarray, tets: np.ndarray) -> np.ndarray:
  """The same elements, each reordered so its signed volume is positive."""
  tets = np.array(tets, dtype=np.int64, copy=True)
  negative = signed_volumes(nodes, tets) < 0
  tets[negative] = tets[negative][:, [0, 2, 1, 3]]
  return tets


def boundary_faces(tets: np.ndarray) -> np.ndarray:
  """Faces used by exactly one element, wound so their normal points out of that element."""
  # Face k of a positively oriented tet omits node k; these windings point outward.
  local = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])
  faces = tets[:, local].reshape(-1, 3)
  key = np.sort(faces, axis=1)
  _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
  return faces[counts[inverse.ravel()] == 1]


def structured_box(extents: tuple[float, float, float], counts: tuple[int, int, int]) -> TetMesh:
  """A box centred at the origin as a structured tetrahedral mesh (Kuhn: 6 tets per cell).

  extents: edge lengths [m], shape (3,); counts: nodes per axis (≥ 2 each). Analytic test objects
  and benchmark objects whose node count is exact and needs no mesher.
  """
  axes = [np.linspace(-e / 2, e / 2, c) for e, c in zip(extents, counts)]
  nodes = np.array(list(itertools.product(*axes)))
  index = np.arange(len(nodes)).reshape(counts)
  tets = []
  for cell in itertools.product(*(range(c - 1) for c in counts)):
    for order in itertools.permutations(range(3)):
      corner = np.array(cell)
      tet = [index[tuple(corner)]]
      for axis in order:
        corner = corner.copy()
        corner[axis] += 1
        tet.append(index[tuple(corner)])
      tets.append(tet)
  return TetMesh(nodes=nodes, tets=oriented(nodes, np.array(tets)))
