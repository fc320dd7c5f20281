"""Reading and writing surface and tetrahedral meshes.

Surface meshes (OBJ, STL, PLY, OFF, GLB) go through trimesh. Tetrahedral meshes: gmsh ``.msh``
(2.2 or 4.1, via meshio), medit ``.mesh`` (fTetWild's output, via meshio) and DefGraspSim's
``.tet`` (lines ``v x y z`` and ``t i j k l``, zero-based).
"""

from __future__ import annotations

import enum
import io
import pathlib
import warnings

import numpy as np
import trimesh

from mjdefgrasp.errors import InputError
from mjdefgrasp.tetra.tetmesh import TetMesh, oriented


class MeshKind(enum.Enum):
  SURFACE = "surface"
  TETRAHEDRAL = "tetrahedral"


SURFACE_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb", ".gltf")
TET_SUFFIXES = (".msh", ".mesh", ".tet")


def mesh_kind(path: pathlib.Path) -> MeshKind:
  suffix = path.suffix.lower()
  if suffix in SURFACE_SUFFIXES:
    return MeshKind.SURFACE
  if suffix in TET_SUFFIXES:
    return MeshKind.TETRAHEDRAL
  known = ", ".join(SURFACE_SUFFIXES + TET_SUFFIXES)
  raise InputError(f"{path}: unknown mesh format {suffix or '(no extension)'!r}; expected one of {known}")


def _check_readable(path: pathlib.Path) -> None:
  if not path.exists():
    raise InputError(f"{path}: no such file")
  if not path.is_file():
    raise InputError(f"{path}: not a file")
  if path.stat().st_size == 0:
    raise InputError(f"{path}: file is empty")


def load_surface(path: str | pathlib.Path) -> trimesh.Trimesh:
  """Reads a triangle surface; scenes (GLB, multi-object OBJ) are merged into one mesh.

  Returns the raw mesh without repair or unit checks (mesh.check does those).
  """
  path = pathlib.Path(path)
  _check_readable(path)
  try:
    with warnings.catch_warnings():
      warnings.simplefilter("ignore")
      loaded = trimesh.load(path, force="mesh", process=False)
  except Exception as exc:  # trimesh raises many types for corrupt files; all mean "unreadable"
    raise InputError(f"{path}: cannot read mesh ({type(exc).__name__}: {_first_line(exc)})") from exc
  if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0 or len(loaded.vertices) == 0:
    raise InputError(f"{path}: mesh has no triangles")
  return loaded


def load_tetmesh(path: str | pathlib.Path) -> TetMesh:
  """Reads a tetrahedral mesh and orients every element positively."""
  path = pathlib.Path(path)
  _check_readable(path)
  suffix = path.suffix.lower()
  if suffix == ".tet":
    nodes, tets = _read_tet(path)
  elif suffix == ".mesh":
    nodes, tets = _read_medit(path)
  else:
    nodes, tets = _read_gmsh(path)
  if len(tets) == 0:
    raise InputError(f"{path}: no tetrahedra in file")
  if not np.all(np.isfinite(nodes)):
    raise InputError(f"{path}: node coordinates contain NaN or inf")
  if tets.min() < 0 or tets.max() >= len(nodes):
    raise InputError(f"{path}: element refers to node {int(tets.max())} but the file has {len(nodes)} nodes")
  return TetMesh(nodes, oriented(nodes, tets))


def _read_gmsh(path: pathlib.Path) -> tuple[np.ndarray, np.ndarray]:
  import meshio.gmsh  # meshio is slow to import and only .msh files need it

  try:
    with warnings.catch_warnings():
      warnings.simplefilter("ignore")
      # The gmsh reader itself: meshio.read() calls sys.exit when no reader recognises a file.
      mesh = meshio.gmsh.read(path)
  except Exception as exc:  # meshio raises ReadError, ValueError, IndexError... for malformed files
    raise InputError(f"{path}: cannot read tetrahedral mesh ({type(exc).__name__}: {_first_line(exc)})") from exc
  blocks = [c.data for c in mesh.cells if c.type == "tetra"]
  if not blocks:
    raise InputError(f"{path}: file has no tetrahedra (cell types: {sorted({c.type for c in mesh.cells})})")
  return np.asarray(mesh.points, dtype=np.float64)[:, :3], np.concatenate(blocks).astype(np.int64)


def _read_tet(path: pathlib.Path) -> tuple[np.ndarray, np.ndarray]:
  nodes, tets = [], []
  with open(path, encoding="utf-8", errors="replace") as f:
    for number, line in enumerate(f, start=1):
      fields = line.split()
      if not fields or fields[0].startswith("#"):
        continue
      try:
        if fields[0] == "v":
          nodes.append([float(x) for x in fields[1:4]])
        elif fields[0] == "t":
          tets.append([int(x) for x in fields[1:5]])
        else:
          raise ValueError(f"unknown record {fields[0]!r}")
        if len(fields) < (4 if fields[0] == "v" else 5):
          raise ValueError("too few values")
      except ValueError as exc:
        raise InputError(f"{path}:{number}: malformed .tet line ({exc})") from None
  return np.asarray(nodes, dtype=np.float64).reshape(-1, 3), np.asarray(tets, dtype=np.int64).reshape(-1, 4)


def _read_medit(path: pathlib.Path) -> tuple[np.ndarray, np.ndarray]:
  # Our own ASCII reader: meshio parses medit coordinates in single precision.
  tokens = path.read_text(errors="replace").split()
  sections: dict[str, np.ndarray] = {}
  width = {"Vertices": 4, "Tetrahedra": 5}
  i = 0
  try:
    while i < len(tokens):
      key = tokens[i]
      if key in width:
        count = int(tokens[i + 1])
        start, stop = i + 2, i + 2 + count * width[key]
        if stop > len(tokens):
          raise ValueError(f"section {key} is truncated")
        sections[key] = np.array(tokens[start:stop], dtype=np.float64).reshape(count, width[key])
        i = stop
      elif key == "Dimension" and tokens[i + 1] != "3":
        raise ValueError(f"dimension {tokens[i + 1]}, expected 3")
      else:
        i += 1
  except (ValueError, IndexError) as exc:
    raise InputError(f"{path}: cannot read medit mesh ({exc})") from None
  if "Vertices" not in sections:
    raise InputError(f"{path}: medit mesh has no Vertices section")
  if "Tetrahedra" not in sections:
    raise InputError(f"{path}: file has no tetrahedra")
  return sections["Vertices"][:, :3], sections["Tetrahedra"][:, :4].astype(np.int64) - 1


TET_WRITE_SUFFIXES = (".msh", ".mesh", ".tet")


def save_tetmesh(mesh: TetMesh, path: str | pathlib.Path) -> pathlib.Path:
  """Writes ``.msh`` (gmsh 2.2 ASCII, the layout MuJoCo's flexcomp type="gmsh" reads), ``.mesh`` or ``.tet``."""
  path = pathlib.Path(path)
  suffix = path.suffix.lower()
  if suffix == ".msh":
    text = gmsh22_text(mesh)
  elif suffix == ".tet":
    text = _tet_text(mesh)
  elif suffix == ".mesh":
    text = _medit_text(mesh)
  else:
    raise InputError(f"{path}: cannot write tetrahedral mesh format {suffix!r}; use {', '.join(TET_WRITE_SUFFIXES)}")
  path.write_text(text)
  return path


def gmsh22_text(mesh: TetMesh) -> str:
  out = io.StringIO()
  out.write("$MeshFormat\n2.2 0 8\n$EndMeshFormat\n$Nodes\n")
  out.write(f"{mesh.num_nodes}\n")
  for i, (x, y, z) in enumerate(mesh.nodes.tolist(), start=1):
    out.write(f"{i} {x!r} {y!r} {z!r}\n")
  out.write(f"$EndNodes\n$Elements\n{mesh.num_elements}\n")
  for i, t in enumerate((mesh.tets + 1).tolist(), start=1):
    # element type 4 = 4-node tetrahedron; two tags (physical, elementary entity)
    out.write(f"{i} 4 2 1 1 {t[0]} {t[1]} {t[2]} {t[3]}\n")
  out.write("$EndElements\n")
  return out.getvalue()


def _tet_text(mesh: TetMesh) -> str:
  out = io.StringIO()
  out.write(f"# Tetrahedral mesh written by mjdefgrasp\n# {mesh.num_nodes} vertices\n# {mesh.num_elements} tetrahedra\n")
  for x, y, z in mesh.nodes.tolist():
    out.write(f"v {x!r} {y!r} {z!r}\n")
  for t in mesh.tets.tolist():
    out.write(f"t {t[0]} {t[1]} {t[2]} {t[3]}\n")
  return out.getvalue()


def _medit_text(mesh: TetMesh) -> str:
  out = io.StringIO()
  out.write("MeshVersionFormatted 1\nDimension 3\n")
  out.write(f"Vertices\n{mesh.num_nodes}\n")
  for x, y, z in mesh.nodes.tolist():
    out.write(f"{x!r} {y!r} {z!r} 0\n")
  out.write(f"Tetrahedra\n{mesh.num_elements}\n")
  for t in (mesh.tets + 1).tolist():
    out.write(f"{t[0]} {t[1]} {t[2]} {t[3]} 0\n")
  out.write("End\n")
  return out.getvalue()


def _first_line(exc: BaseException) -> str:
  text = str(exc).strip().splitlines()
  return text[0][:200] if text else "no details"
