"""Element-quality report of a tetrahedral mesh."""

from __future__ import annotations

import dataclasses

import numpy as np

from mjdefgrasp.tetra.tetmesh import TetMesh

_EDGE_PAIRS = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])
# The two faces meeting at edge (a, b) are the ones omitting each of the other two nodes.
_OPPOSITE = np.array([[2, 3], [1, 3], [1, 2], [0, 3], [0, 2], [0, 1]])


@dataclasses.dataclass(frozen=True, kw_only=True)
class QualityReport:
  """Attributes:

  nodes, elements: counts.
  min_dihedral_deg, max_dihedral_deg: extreme dihedral angles over all elements [deg].
  min_volume, mean_volume: element volumes [m³].
  inverted: elements with non-positive signed volume (must be 0).
  volume: total tetrahedral volume [m³].
  surface_volume: volume enclosed by the input surface [m³], or NaN if there was none.
  volume_error: (volume − surface_volume) / surface_volume [-], NaN without a surface.
  mean_edge: mean edge length [m].
  """

  nodes: int
  elements: int
  min_dihedral_deg: float
  max_dihedral_deg: float
  min_volume: float
  mean_volume: float
  inverted: int
  volume: float
  surface_volume: float
  volume_error: float
  mean_edge: float

  def summary(self) -> str:
    return (
      f"{self.nodes} nodes, {self.elements} tets, dihedral {self.min_dihedral_deg:.1f}-{self.max_dihedral_deg:.1f} deg, "
      f"min volume {self.min_volume:.3g} m^3, inverted {self.inverted}, volume {self.volume:.4g} m^3"
      + (f" ({100 * self.volume_error:+.2f} % vs surface)" if np.isfinite(self.volume_error) else "")
    )


def dihedral_angles(nodes: np.ndarray, tets: np.ndarray) -> np.ndarray:
  """The six interior dihedral angles of each element [rad], shape (T, 6)."""
  x = nodes[tets]  # (T, 4, 3)
  a = x[:, _EDGE_PAIRS[:, 0]]
  b = x[:, _EDGE_PAIRS[:, 1]]
  c = x[:, _OPPOSITE[:, 0]]
  d = x[:, _OPPOSITE[:, 1]]
  edge = b - a
  edge /= np.linalg.norm(edge, axis=-1, keepdims=True)

  def _perp(p):
    v = p - a
    v -= np.sum(v * edge, axis=-1, keepdims=True) * edge
    return v / np.linalg.norm(v, axis=-1, keepdims=True)

  cosine = np.clip(np.sum(_perp(c) * _perp(d), axis=-1), -1.0, 1.0)
  return np.arccos(cosine)


def quality_report(mesh: TetMesh, *, surface_volume: float = float("nan")) -> QualityReport:
  angles = np.degrees(dihedral_angles(mesh.nodes, mesh.tets))
  volumes = mesh.signed_volumes
  edges = mesh.nodes[mesh.tets[:, _EDGE_PAIRS[:, 1]]] - mesh.nodes[mesh.tets[:, _EDGE_PAIRS[:, 0]]]
  volume = float(volumes.sum())
  return QualityReport(
    nodes=mesh.num_nodes,
    elements=mesh.num_elements,
    min_dihedral_deg=float(angles.min()),
    max_dihedral_deg=float(angles.max()),
    min_volume=float(volumes.min()),
    mean_volume=float(volumes.mean()),
    inverted=int((volumes <= 0).sum()),
    volume=volume,
    surface_volume=float(surface_volume),
    volume_error=(volume - surface_volume) / surface_volume if np.isfinite(surface_volume) and surface_volume > 0 else float("nan"),
    mean_edge=float(np.linalg.norm(edges, axis=-1).mean()),
  )
