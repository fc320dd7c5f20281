"""The rigid twin: a convex decomposition (CoACD) of the object surface.

Used for fast hand–object collision checks in the grasp sampler and as the ``rigid`` material
baseline (the same grasp on an undeformable object).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import pathlib

import numpy as np
import trimesh

from mjdefgrasp._files import atomic_save_npz
from mjdefgrasp.tetra.mesher import default_cache_dir

_CACHE_FORMAT = 1


@dataclasses.dataclass(frozen=True, kw_only=True)
class RigidTwinConfig:
  """CoACD settings. concavity: allowed concavity [-] (CoACD's threshold); max_parts: part cap."""

  concavity: float = 0.08
  max_parts: int = 16
  resolution: int = 1000
  search_iterations: int = 60
  seed: int = 0


def convex_parts(
  surface: trimesh.Trimesh,
  *,
  config: RigidTwinConfig = RigidTwinConfig(),
  cache_dir: pathlib.Path | None = None,
) -> list[trimesh.Trimesh]:
  """Convex parts whose union approximates the surface [m]; cached by content hash."""
  digest = hashlib.sha256()
  digest.update(np.round(np.asarray(surface.vertices, dtype=np.float64), 9).tobytes())
  digest.update(np.asarray(surface.faces, dtype=np.int64).tobytes())
  digest.update(json.dumps({**dataclasses.asdict(config), "format": _CACHE_FORMAT}, sort_keys=True).encode())
  cache_file = (cache_dir or default_cache_dir()) / "rigid" / f"{digest.hexdigest()}.npz"
  if cache_file.exists():
    data = np.load(cache_file)
    return [
      trimesh.Trimesh(data[f"v{i}"], data[f"f{i}"], process=False) for i in range(int(data["count"]))
    ]
  if surface.is_convex:
    parts = [surface.convex_hull]
  else:
    import coacd

    coacd.set_log_level("error")
    raw = coacd.run_coacd(
      coacd.Mesh(np.asarray(surface.vertices), np.asarray(surface.faces)),
      threshold=config.concavity,
      max_convex_hull=config.max_parts,
      resolution=config.resolution,
      mcts_iterations=config.search_iterations,
      seed=config.seed,
    )
    parts = [trimesh.Trimesh(v, f, process=True).convex_hull for v, f in raw]
  cache_file.parent.mkdir(parents=True, exist_ok=True)
  arrays = {"count": len(parts)}
  for i, part in enumerate(parts):
    arrays[f"v{i}"] = np.asarray(part.vertices)
    arrays[f"f{i}"] = np.asarray(part.faces)
  atomic_save_npz(cache_file, **arrays)
  return parts
