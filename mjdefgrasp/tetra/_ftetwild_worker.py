"""Runs fTetWild in a child process: ``python -m mjdefgrasp.tetra._ftetwild_worker IN.npz OUT.npz``.

fTetWild writes scratch files into the working directory and can abort the process on pathological
input, so the parent runs it here, in a temporary directory, and reads the result back.
"""

from __future__ import annotations

import json
import sys

import numpy as np


def main(argv: list[str]) -> int:
  import pytetwild

  source, target = argv
  data = np.load(source)
  options = json.loads(str(data["options"]))
  nodes, tets = pytetwild.tetrahedralize(
    np.ascontiguousarray(data["vertices"], dtype=np.float64),
    np.ascontiguousarray(data["faces"], dtype=np.int32),
    edge_length_abs=options["edge_length"],
    epsilon=options["epsilon"],
    num_threads=options["num_threads"],
    coarsen=options["coarsen"],
    quiet=True,
  )
  np.savez(target, nodes=np.asarray(nodes, dtype=np.float64), tets=np.asarray(tets, dtype=np.int64))
  return 0


if __name__ == "__main__":
  sys.exit(main(sys.argv[1:]))
