"""From what the user names (a primitive or a mesh file) to a checked volumetric object."""

from __future__ import annotations

import dataclasses
import json
import pathlib

import numpy as np
import trimesh

from mjdefgrasp import _paths
from mjdefgrasp.errors import InputError
from mjdefgrasp.mesh import check, io, primitives
from mjdefgrasp.tetra import mesher
from mjdefgrasp.tetra.quality import QualityReport, quality_report
from mjdefgrasp.tetra.tetmesh import TetMesh


@dataclasses.dataclass(frozen=True, kw_only=True)
class ObjectGeometry:
  """A graspable object in its own mesh frame [m].

  Attributes:
    name: primitive name or file stem.
    description: primitive size or source path.
    surface: closed boundary surface (the input surface, or the tetrahedral boundary).
    tet: volumetric mesh filling the surface.
    quality: element-quality report, with the volume error against the surface.
    surface_report: what repair did (surface inputs only).
    notices: one-line notices for the user (simplification, cache).
    mesh_seconds: wall time of tetrahedralization [s] (≈0 when cached).
    cached: the tetrahedra came from a cache or the shipped primitive meshes.
  """

  name: str
  description: str
  surface: trimesh.Trimesh
  tet: TetMesh
  quality: QualityReport
  surface_report: check.SurfaceReport | None
  notices: tuple[str, ...]
  mesh_seconds: float
  cached: bool


def load_object(
  source: str | pathlib.Path,
  *,
  scale: float = 1.0,
  tetra: mesher.TetraConfig = mesher.TetraConfig(),
  cache_dir: pathlib.Path | None = None,
  use_cache: bool = True,
) -> ObjectGeometry:
  """Resolves a primitive name or a surface/tetrahedral mesh file into an ObjectGeometry.

  Raises:
    InputError: unknown name or format, unreadable file, bad geometry, wrong units.
  """
  text = str(source)
  notices: list[str] = []
  if primitives.is_primitive(text):
    if scale != 1.0:
      raise InputError(f"primitives have fixed SI sizes; --scale does not apply to {text!r}")
    surface, report = check.prepare_surface(primitives.make_primitive(text), source=text)
    shipped = _shipped_primitive(text, surface, tetra) if use_cache else None
    if shipped is not None:
      tet = shipped
      return ObjectGeometry(
        name=text,
        description=primitives.PRIMITIVES[text].size,
        surface=surface,
        tet=tet,
        quality=quality_report(tet, surface_volume=float(surface.volume)),
        surface_report=report,
        notices=tuple(notices),
        mesh_seconds=0.0,
        cached=True,
      )
    result = mesher.tetrahedralize(surface, config=tetra, cache_dir=cache_dir, use_cache=use_cache, source=text)
    return ObjectGeometry(
      name=text,
      description=primitives.PRIMITIVES[text].size,
      surface=surface,
      tet=result.mesh,
      quality=result.quality,
      surface_report=report,
      notices=tuple(notices),
      mesh_seconds=result.seconds,
      cached=result.cached,
    )

  path = pathlib.Path(text)
  kind = io.mesh_kind(path) if path.suffix else None
  if kind is None:
    if not path.exists():
      raise InputError(f"{text!r} is neither a primitive ({', '.join(primitives.PRIMITIVES)}) nor an existing mesh file")
    kind = io.mesh_kind(path)
  if kind is io.MeshKind.TETRAHEDRAL:
    return _from_tetmesh(path, scale=scale)

  raw = io.load_surface(path)
  surface, report = check.prepare_surface(
    raw, scale=scale, source=str(path), notices=notices, element_size=tetra.element_size,
    relative_element_size=tetra.relative_element_size,
  )
  result = mesher.tetrahedralize(surface, config=tetra, cache_dir=cache_dir, use_cache=use_cache, source=str(path))
  if result.cached:
    notices.append(f"{path}: tetrahedra read from cache ({result.cache_key[:12]})")
  _check_volume(result.quality, source=str(path))
  # The surface check counts shells whose boxes overlap as one body (a cavity's wall, a CAD
  # union); the tetrahedra tell for certain, so a part through or inside another without
  # touching it (a peg through a ring) is refused here.
  _check_one_body(result.mesh, source=str(path), parts="parts inside or through one another, not touching")
  return ObjectGeometry(
    name=path.stem,
    description=str(path),
    surface=surface,
    tet=result.mesh,
    quality=result.quality,
    surface_report=report,
    notices=tuple(notices),
    mesh_seconds=result.seconds,
    cached=result.cached,
  )


# fTetWild keeps the boundary within its envelope; a larger volume change means it dropped or
# filled a part of the object (thin walls, self-intersections).
MAX_VOLUME_ERROR = 0.02


def _check_volume(quality: QualityReport, *, source: str) -> None:
  if np.isfinite(quality.volume_error) and abs(quality.volume_error) > MAX_VOLUME_ERROR:
    raise InputError(
      f"{source}: tetrahedral volume differs from the surface's by {100 * quality.volume_error:+.1f} % "
      "(thin or self-intersecting geometry); try a smaller --element-size"
    )


def _check_one_body(tet: TetMesh, *, source: str, parts: str) -> None:
  """Refuses a mesh whose elements form several bodies (groups sharing no node), each of which
  the FEM would move apart from the others; parts: what they are, for the message."""
  if tet.num_bodies > 1:
    raise InputError(f"{source}: mesh has {tet.num_bodies} disjoint bodies ({parts}); give one object per mesh")


def _from_tetmesh(path: pathlib.Path, *, scale: float) -> ObjectGeometry:
  if not np.isfinite(scale) or scale <= 0:
    raise InputError(f"--scale must be a positive number, got {scale}")
  loaded = io.load_tetmesh(path)
  tet = mesher.clean(loaded.nodes * scale, loaded.tets, source=str(path))
  check.check_extent(np.ptp(tet.nodes, axis=0), source=str(path))
  _check_one_body(tet, source=str(path), parts="element groups sharing no node")
  surface = trimesh.Trimesh(tet.nodes, tet.boundary_faces, process=True)
  if not surface.is_watertight:
    raise InputError(f"{path}: the tetrahedral mesh's boundary is not a closed manifold surface")
  return ObjectGeometry(
    name=path.stem,
    description=str(path),
    surface=surface,
    tet=tet,
    quality=quality_report(tet, surface_volume=float(surface.volume)),
    surface_report=None,
    notices=(),
    mesh_seconds=0.0,
    cached=False,
  )


def _shipped_primitive(name: str, surface: trimesh.Trimesh, tetra: mesher.TetraConfig) -> TetMesh | None:
  """The mesh shipped in models/primitives/ if it was made from this exact surface and config."""
  folder = _paths.models_dir() / "primitives"
  index_file = folder / "index.json"
  if not index_file.exists():
    return None
  entry = json.loads(index_file.read_text()).get(name)
  if entry is None or entry["input_key"] != mesher.input_key(surface, tetra):
    return None
  return io.load_tetmesh(folder / entry["file"])
