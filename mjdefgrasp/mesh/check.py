"""Validation, repair, unit checks and simplification of surface meshes before meshing."""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph
import trimesh

from mjdefgrasp.errors import InputError
from mjdefgrasp.tetra.mesher import DEFAULT_RELATIVE_ELEMENT_SIZE

# A hand-sized object for an 8 cm parallel jaw: larger than a metre almost always means the file
# is in millimetres; smaller than 5 mm cannot be grasped meaningfully by the Franka pads.
MAX_PLAUSIBLE_EXTENT = 1.0  # [m]
MIN_PLAUSIBLE_EXTENT = 0.005  # [m]
# fTetWild's run time and node count follow the input's detail, not only the target element size;
# a surface with more faces than this is decimated first, to about SIMPLIFIED_FACES_PER_ELEMENT_AREA
# triangles per element-edge² of surface (clamped), i.e. triangles a few times finer than the elements.
MAX_MESHER_FACES = 20_000
MIN_SIMPLIFIED_FACES = 2_000
SIMPLIFIED_FACES_PER_ELEMENT_AREA = 8.0


@dataclasses.dataclass(frozen=True, kw_only=True)
class SurfaceReport:
  """What repair did and what the surface looks like afterwards.

  Attributes:
    vertices, faces: counts after repair.
    merged_vertices: duplicate vertices merged.
    removed_faces: degenerate or duplicate faces removed.
    fixed_winding: whether face winding or normals were flipped to point outward.
    watertight: whether the repaired surface is closed and manifold.
    volume: enclosed volume [m³] (meaningful when watertight).
    extents: bounding-box extents [m], shape (3,).
    simplified_from: face count before decimation, or None.
  """

  vertices: int
  faces: int
  merged_vertices: int
  removed_faces: int
  fixed_winding: bool
  watertight: bool
  volume: float
  extents: tuple[float, float, float]
  simplified_from: int | None = None


def prepare_surface(
  mesh: trimesh.Trimesh,
  *,
  scale: float = 1.0,
  source: str = "mesh",
  notices: list[str] | None = None,
  element_size: float | None = None,
  relative_element_size: float = DEFAULT_RELATIVE_ELEMENT_SIZE,
) -> tuple[trimesh.Trimesh, SurfaceReport]:
  """Scales, repairs and checks a surface so fTetWild can fill it.

  Args:
    mesh: the raw surface in file units.
    scale: factor to metres (0.001 for a file in millimetres).
    source: name used in error messages.
    notices: receives one-line notices (simplification) for the user.
    element_size: target element edge [m] that sets the decimation target of dense surfaces;
      None = relative_element_size [-] times the bounding-box diagonal (as the mesher's edge).

  Raises:
    InputError: NaN/inf vertices, zero extent or volume, implausible size, a surface that
      stays open after repair, or several disjoint bodies.
  """
  if not np.isfinite(scale) or scale <= 0:
    raise InputError(f"--scale must be a positive number, got {scale}")
  vertices = np.asarray(mesh.vertices, dtype=np.float64)
  faces = np.asarray(mesh.faces, dtype=np.int64)
  if len(vertices) == 0 or len(faces) == 0:
    raise InputError(f"{source}: mesh is empty")
  if not np.all(np.isfinite(vertices)):
    raise InputError(f"{source}: vertex coordinates contain NaN or inf")
  if faces.min() < 0 or faces.max() >= len(vertices):
    raise InputError(f"{source}: a face refers to a vertex that does not exist")

  mesh = trimesh.Trimesh(vertices * scale, faces, process=False)
  check_extent(mesh.extents, source=source)

  before_vertices, before_faces = len(mesh.vertices), len(mesh.faces)
  mesh.merge_vertices(digits_vertex=9)
  valid = mesh.nondegenerate_faces(height=1e-12) & mesh.unique_faces()
  mesh.update_faces(valid)
  mesh.remove_unreferenced_vertices()
  merged = before_vertices - len(mesh.vertices)
  removed = before_faces - len(mesh.faces)
  if len(mesh.faces) < 4:
    raise InputError(f"{source}: degenerate mesh (fewer than 4 valid triangles after repair)")

  trimesh.repair.fill_holes(mesh)
  was_wound = mesh.is_winding_consistent
  trimesh.repair.fix_winding(mesh)
  fixed = not was_wound
  if mesh.is_watertight and mesh.volume < 0:
    mesh.invert()
    fixed = True

  simplified_from = None
  if len(mesh.faces) > MAX_MESHER_FACES:
    simplified_from = len(mesh.faces)
    edge = element_size or relative_element_size * float(np.linalg.norm(mesh.extents))
    target = int(np.clip(SIMPLIFIED_FACES_PER_ELEMENT_AREA * mesh.area / edge**2, MIN_SIMPLIFIED_FACES, MAX_MESHER_FACES))
    mesh = _decimate(mesh, target)
    if notices is not None:
      notices.append(
        f"{source}: {simplified_from} faces simplified to {len(mesh.faces)} before tetrahedralization"
      )

  if not mesh.is_watertight:
    # fTetWild can fill mildly open surfaces, but an open surface has no defined volume, so the
    # mass and the volume check would be meaningless.
    raise InputError(
      f"{source}: surface is not watertight after repair ({_boundary_edge_count(mesh)} open edges); "
      "close it in a mesh editor or pass a tetrahedral mesh"
    )
  volume = float(mesh.volume)
  if volume <= 1e-12 * max(mesh.extents) ** 3 or volume <= 0:
    raise InputError(f"{source}: mesh encloses zero volume (flat or degenerate geometry)")
  bodies = body_count(mesh)
  if bodies > 1:
    raise InputError(f"{source}: mesh has {bodies} disjoint bodies; give one object per mesh")

  report = SurfaceReport(
    vertices=len(mesh.vertices),
    faces=len(mesh.faces),
    merged_vertices=merged,
    removed_faces=removed,
    fixed_winding=fixed,
    watertight=True,
    volume=volume,
    extents=tuple(float(e) for e in mesh.extents),
    simplified_from=simplified_from,
  )
  return mesh, report


def check_extent(extents, *, source: str) -> None:
  """Rejects objects whose size says the units are wrong."""
  extents = np.asarray(extents, dtype=np.float64)
  largest = float(extents.max())
  if largest <= 0:
    raise InputError(f"{source}: mesh has zero extent (all vertices coincide)")
  if largest > MAX_PLAUSIBLE_EXTENT:
    raise InputError(
      f"{source}: object is {largest:.3g} m across; this looks like millimetres or centimetres "
      "(pass --scale 0.001 or --scale 0.01 to convert to metres)"
    )
  if largest < MIN_PLAUSIBLE_EXTENT:
    raise InputError(
      f"{source}: object is only {largest * 1000:.3g} mm across, implausibly small for an 8 cm gripper "
      "(wrong units? pass --scale to convert to metres)"
    )


def body_count(mesh: trimesh.Trimesh) -> int:
  """Solids a closed surface bounds: its connected shells, where shells whose bounding boxes
  overlap (directly or through others) count as one.

  A shell is not a body of its own when it lines a cavity (the flask's inner wall) or overlaps
  another shell (the parts of a CAD union); either way their boxes overlap. Shells whose boxes
  are apart are disjoint for certain. Disjoint shells within overlapping boxes (a peg through a
  ring, not touching it) count as one body: a one-piece object is never taken for several (the
  tetrahedra the mesher makes of it are counted again exactly, in mesh.source).
  """
  labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(mesh.faces))
  shells = int(labels.max()) + 1
  if shells == 1:
    return 1
  triangles = mesh.triangles
  low = np.full((shells, 3), np.inf)
  high = np.full((shells, 3), -np.inf)
  np.minimum.at(low, labels, triangles.min(axis=1))
  np.maximum.at(high, labels, triangles.max(axis=1))
  overlap = np.all((low[:, None] <= high[None]) & (low[None] <= high[:, None]), axis=2)
  bodies, _ = scipy.sparse.csgraph.connected_components(scipy.sparse.csr_array(overlap), directed=False)
  return int(bodies)


def _decimate(mesh: trimesh.Trimesh, target_faces: int) -> trimesh.Trimesh:
  import pyvista  # VTK's quadric decimation; pyvista ships with pytetwild

  faces = np.hstack([np.full((len(mesh.faces), 1), 3), mesh.faces]).ravel()
  poly = pyvista.PolyData(np.asarray(mesh.vertices), faces)
  reduced = poly.decimate(1.0 - target_faces / len(mesh.faces))
  out = trimesh.Trimesh(np.asarray(reduced.points), reduced.faces.reshape(-1, 4)[:, 1:], process=True)
  trimesh.repair.fix_winding(out)
  if out.is_watertight and out.volume < 0:
    out.invert()
  return out


def _boundary_edge_count(mesh: trimesh.Trimesh) -> int:
  edges = mesh.edges_sorted
  _, counts = np.unique(edges, axis=0, return_counts=True)
  return int((counts == 1).sum())
