"""Regenerates the shipped tetrahedral meshes of the nine primitives (models/primitives/).

fTetWild is not deterministic between runs, so the primitives' meshes are made once and shipped:
every machine then simulates the same nodes. Run after changing the default meshing settings:
python tools/make_primitives.py; after changing some primitives, name them (the others keep
their meshes and index entries): python tools/make_primitives.py cylinder
"""

from __future__ import annotations

import argparse
import json
import pathlib
from importlib.metadata import version

from mjdefgrasp.mesh import check, io, primitives
from mjdefgrasp.tetra import mesher

ROOT = pathlib.Path(__file__).resolve().parents[1]


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("names", nargs="*", metavar="NAME", help="primitives to remesh (default: all nine)")
  names = parser.parse_args().names or list(primitives.PRIMITIVES)
  unknown = sorted(set(names) - set(primitives.PRIMITIVES))
  if unknown:
    parser.error(f"unknown primitive {unknown[0]!r}; choose from {', '.join(primitives.PRIMITIVES)}")
  folder = ROOT / "models" / "primitives"
  folder.mkdir(parents=True, exist_ok=True)
  config = mesher.TetraConfig()
  index_file = folder / "index.json"
  kept = json.loads(index_file.read_text()) if index_file.exists() else {}
  index = {}
  for name, primitive in primitives.PRIMITIVES.items():
    if name not in names:
      index[name] = kept[name]
      continue
    surface, _ = check.prepare_surface(primitives.make_primitive(name), source=name)
    result = mesher.tetrahedralize(surface, config=config, use_cache=False, source=name)
    file_name = f"{name}.msh"
    io.save_tetmesh(result.mesh, folder / file_name)
    index[name] = {
      "file": file_name,
      "size": primitive.size,
      "input_key": mesher.input_key(surface, config),
      "mesher": f"pytetwild-{version('pytetwild')}",  # provenance only: the mesh is used under any version
      "nodes": result.mesh.num_nodes,
      "elements": result.mesh.num_elements,
      "volume_m3": result.mesh.volume,
      "min_dihedral_deg": result.quality.min_dihedral_deg,
    }
    print(f"{name:12s} {result.seconds:5.1f} s  {result.quality.summary()}", flush=True)
  index_file.write_text(json.dumps(index, indent=2) + "\n")


if __name__ == "__main__":
  main()
