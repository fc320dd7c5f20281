"""Surface → tetrahedra with fTetWild (pytetwild), with a content-addressed cache.

fTetWild is not deterministic from run to run (its optimisation visits elements in a
time-dependent order), so determinism comes from the cache: the first result for a given surface
and configuration is stored under the hash of both, and every later build reads it back
bit-identically. The nine primitives ship their meshes in ``models/primitives/`` so they are the
same on every machine.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np
import trimesh

from mjdefgrasp._files import atomic_save_npz
from mjdefgrasp.errors import InputError
from mjdefgrasp.tetra.quality import QualityReport, quality_report
from mjdefgrasp.tetra.tetmesh import TetMesh, oriented

# Bumped whenever post-processing changes, so stale cache entries are not reused.
_CACHE_FORMAT = 1
# A hand-sized object (~10 cm) at the default relative size gives a few hundred to ~2,000 nodes.
DEFAULT_RELATIVE_ELEMENT_SIZE = 0.1
# Elements whose volume is below this fraction of the cubed bounding-box diagonal are slivers
# fTetWild failed to optimise: they add nothing to the mass and make the implicit solve
# ill-conditioned, so clean() drops them.
_MIN_VOLUME_FRACTION = 1e-9


@dataclasses.dataclass(frozen=True, kw_only=True)
class TetraConfig:
  """Attributes:

  element_size: target edge length [m]; None = relative_element_size × bounding-box diagonal.
  relative_element_size: target edge length as a fraction of the bounding-box diagonal [-].
  envelope: fTetWild's surface envelope as a fraction of the bounding-box diagonal [-]; the
    tetrahedral boundary stays within it of the input surface.
  timeout: wall-clock limit on the mesher process [s] (a guard against a hung mesher, not physics).
  """

  element_size: float | None = None
  relative_element_size: float = DEFAULT_RELATIVE_ELEMENT_SIZE
  envelope: float = 1e-3
  timeout: float = 600.0

  def __post_init__(self):
    if self.element_size is not None and not (np.isfinite(self.element_size) and self.element_size > 0):
      raise InputError(f"--element-size must be a positive length in metres, got {self.element_size}")
    if not 0 < self.relative_element_size <= 1:
      raise InputError(f"relative element size must be in (0, 1], got {self.relative_element_size}")

  def edge_length(self, surface: trimesh.Trimesh) -> float:
    if self.element_size is not None:
      return float(self.element_size)
    return float(self.relative_element_size * np.linalg.norm(surface.extents))


@dataclasses.dataclass(frozen=True, kw_only=True)
class TetraResult:
  """mesh: the volumetric mesh; quality: its report; cached: read from the cache; seconds: wall time [s]."""

  mesh: TetMesh
  quality: QualityReport
  cache_key: str
  cached: bool
  seconds: float


def default_cache_dir() -> pathlib.Path:
  root = os.environ.get("MJDEFGRASP_CACHE") or os.path.join(
    os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "mjdefgrasp"
  )
  return pathlib.Path(root)


def cache_key(surface: trimesh.Trimesh, config: TetraConfig) -> str:
  """What a cached mesh was made from: the surface, the settings and the mesher's version."""
  # The mesher's version from its metadata: importing pytetwild would load VTK through pyvista.
  from importlib.metadata import version

  return _digest(surface, config, mesher=f"pytetwild-{version('pytetwild')}")


def input_key(surface: trimesh.Trimesh, config: TetraConfig) -> str:
  """The surface and settings a mesh was made from, whatever mesher version made it.

  Identifies the shipped primitive meshes: those are assets, used as shipped under any release
  of the mesher (re-meshing would give every machine different nodes, fTetWild being
  non-deterministic), while the cache stays keyed per version.
  """
  return _digest(surface, config)


def _digest(surface: trimesh.Trimesh, config: TetraConfig, **extra: str) -> str:
  digest = hashlib.sha256()
  # Rounded to 1 nm so a last-bit difference between platforms does not change the key.
  digest.update(np.round(np.asarray(surface.vertices, dtype=np.float64), 9).tobytes())
  digest.update(np.asarray(surface.faces, dtype=np.int64).tobytes())
  settings = {
    "edge_length": round(config.edge_length(surface), 12),
    "envelope": config.envelope,
    "format": _CACHE_FORMAT,
    **extra,
  }
  digest.update(json.dumps(settings, sort_keys=True).encode())
  return digest.hexdigest()


def tetrahedralize(
  surface: trimesh.Trimesh,
  *,
  config: TetraConfig = TetraConfig(),
  cache_dir: pathlib.Path | None = None,
  use_cache: bool = True,
  source: str = "mesh",
) -> TetraResult:
  """Fills a watertight surface [m] with tetrahedra.

  Raises:
    InputError: fTetWild failed or produced no usable elements.
  """
  started = time.perf_counter()
  key = cache_key(surface, config)
  cache_file = (cache_dir or default_cache_dir()) / "tet" / f"{key}.npz"
  if use_cache and cache_file.exists():
    data = np.load(cache_file)
    mesh = TetMesh(data["nodes"], data["tets"])
    return TetraResult(
      mesh=mesh,
      quality=quality_report(mesh, surface_volume=float(surface.volume)),
      cache_key=key,
      cached=True,
      seconds=time.perf_counter() - started,
    )

  nodes, tets = _run_ftetwild(surface, config, source=source)
  mesh = clean(nodes, tets, source=source)
  if use_cache:
    cache_file.parent.mkdir(parents=True, exist_ok=True)
    # Through a rename, so a killed build never leaves a truncated entry behind.
    atomic_save_npz(cache_file, nodes=mesh.nodes, tets=mesh.tets)
  return TetraResult(
    mesh=mesh,
    quality=quality_report(mesh, surface_volume=float(surface.volume)),
    cache_key=key,
    cached=False,
    seconds=time.perf_counter() - started,
  )


def clean(nodes: np.ndarray, tets: np.ndarray, *, source: str = "mesh") -> TetMesh:
  """Drops unreferenced nodes and degenerate elements, and orients every element positively."""
  nodes = np.asarray(nodes, dtype=np.float64)
  tets = np.asarray(tets, dtype=np.int64)
  if len(tets) == 0:
    raise InputError(f"{source}: fTetWild produced no tetrahedra (is the surface too thin to fill?)")
  used, inverse = np.unique(tets.ravel(), return_inverse=True)
  nodes, tets = nodes[used], inverse.reshape(-1, 4)
  tets = oriented(nodes, tets)
  mesh = TetMesh(nodes, tets)
  scale = float(np.linalg.norm(np.ptp(nodes, axis=0))) ** 3
  keep = mesh.signed_volumes > _MIN_VOLUME_FRACTION * scale
  if not keep.all():
    mesh = clean(nodes, tets[keep], source=source) if keep.any() else None
    if mesh is None:
      raise InputError(f"{source}: every tetrahedron fTetWild produced is degenerate")
  return mesh


def _run_ftetwild(surface: trimesh.Trimesh, config: TetraConfig, *, source: str):
  options = {
    "edge_length": config.edge_length(surface),
    "epsilon": config.envelope,
    "num_threads": 1,
    "coarsen": False,
  }
  with tempfile.TemporaryDirectory(prefix="mjdefgrasp-tet-") as tmp:
    tmp = pathlib.Path(tmp)
    np.savez(
      tmp / "in.npz",
      vertices=np.asarray(surface.vertices, dtype=np.float64),
      faces=np.asarray(surface.faces, dtype=np.int64),
      options=json.dumps(options),
    )
    cmd = [sys.executable, "-m", "mjdefgrasp.tetra._ftetwild_worker", str(tmp / "in.npz"), str(tmp / "out.npz")]
    env = dict(os.environ)
    package_root = str(pathlib.Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [package_root, env.get("PYTHONPATH")]))
    try:
      proc = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True, timeout=config.timeout)
    except subprocess.TimeoutExpired:
      raise InputError(f"{source}: fTetWild did not finish within {config.timeout:.0f} s") from None
    if proc.returncode != 0 or not (tmp / "out.npz").exists():
      detail = (proc.stderr or proc.stdout or "").strip().splitlines()
      raise InputError(
        f"{source}: fTetWild could not fill the surface (exit {proc.returncode}"
        + (f": {detail[-1][:200]}" if detail else "")
        + ")"
      )
    data = np.load(tmp / "out.npz")
    return data["nodes"], data["tets"]
