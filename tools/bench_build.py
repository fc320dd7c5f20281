"""Build time of each primitive and of a user OBJ, from scratch (no cache), on this machine.

  python tools/bench_build.py [--json PATH]

Each build is: surface → checks/repair → fTetWild → quality report → MJCF → MuJoCo compile.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import tempfile
import time

import trimesh

from mjdefgrasp.material import Material
from mjdefgrasp.mesh import primitives
from mjdefgrasp.mesh.source import load_object
from mjdefgrasp.scene.build import build_scene
from mjdefgrasp.scene.load import load_model


def _build(source) -> dict:
  started = time.perf_counter()
  obj = load_object(source, use_cache=False)
  model = load_model(build_scene(obj, Material()))
  seconds = time.perf_counter() - started
  return {
    "object": str(obj.name),
    "seconds": seconds,
    "mesher_seconds": obj.mesh_seconds,
    "nodes": obj.quality.nodes,
    "elements": obj.quality.elements,
    "min_dihedral_deg": obj.quality.min_dihedral_deg,
    "inverted": obj.quality.inverted,
    "volume_error_pct": 100 * obj.quality.volume_error,
    "nflexvert": int(model.nflexvert),
  }


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__)
  parser.add_argument("--json", default=None)
  args = parser.parse_args()
  rows = []
  with tempfile.TemporaryDirectory() as tmp:
    user = pathlib.Path(tmp) / "user_capsule.obj"
    trimesh.creation.capsule(height=0.06, radius=0.025, count=[24, 24]).export(user)
    for source in [*primitives.PRIMITIVES, user]:
      row = _build(source)
      rows.append(row)
      print(
        f"{row['object']:13s} {row['seconds']:5.2f} s (fTetWild {row['mesher_seconds']:5.2f} s)  {row['nodes']:5d} nodes "
        f"{row['elements']:5d} tets  min dihedral {row['min_dihedral_deg']:4.1f} deg  inverted {row['inverted']}  "
        f"volume {row['volume_error_pct']:+.2f} %",
        flush=True,
      )
  print(f"slowest build: {max(r['seconds'] for r in rows):.2f} s (goal < 10 s each)")
  if args.json:
    pathlib.Path(args.json).write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
  main()
