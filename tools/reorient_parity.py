"""Reorientation on MuJoCo Warp against MuJoCo C from the same fork: the figures behind the
tolerances of tests/test_backend_warp_dynamic.py::test_reorientation_directions_match_mujoco_c.

On the tests' 36-node box (Warp's CPU device), the centred grasp's reorientation fork taken on C,
four directions: prints the deformation [mm] at each recorded angle for
  * C, and C with the fork taken 1 ms later (C's own sensitivity to the fork instant);
  * Warp at each --iterations cap (on the CPU device every solver iteration runs, so the tests cap
    them; the cap, not the model, sets how far Warp is from C).

  PYTHONPATH=. python tools/reorient_parity.py [--iterations 50 200]     (~5 min on 2 cores)
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import sys
import tempfile

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

from test_backend_warp import POSES, PROTOCOL, box_object  # noqa: E402
from test_backend_warp_dynamic import DIRECTIONS, DYNAMIC, SIZES  # noqa: E402

from mjdefgrasp.backends import mujoco_c  # noqa: E402
from mjdefgrasp.backends import warp as warp_backend  # noqa: E402
from mjdefgrasp.backends import warp_dynamic  # noqa: E402
from mjdefgrasp.material import Material  # noqa: E402
from mjdefgrasp.protocol.dynamic import DynamicTest  # noqa: E402
from mjdefgrasp.scene.build import build_scene  # noqa: E402

FORK_SHIFT = 0.001  # [s]


def _row(label: str, deformation: np.ndarray) -> None:
  per_direction = "  ".join(f"{k:2d}: " + " ".join(f"{1e3 * v:.3f}" for v in row) for k, row in zip(DIRECTIONS, deformation))
  print(f"{label:24s} max {1e3 * np.nanmax(deformation):.3f} mm | {per_direction}")


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--iterations", type=int, nargs="+", default=[50, 200])
  args = parser.parse_args()
  scene = build_scene(box_object(pathlib.Path(tempfile.mkdtemp())), Material(young=2e5))
  wgm = warp_backend.prepare(scene, PROTOCOL)
  gm = wgm.grasp
  print(f"deformation [mm] at the recorded angles, directions {DIRECTIONS}")
  forks = {}
  for label, dynamic in (("C", DYNAMIC), ("C, fork 1 ms later", dataclasses.replace(DYNAMIC, fork_delay=DYNAMIC.fork_delay + FORK_SHIFT))):
    _, _, fork = mujoco_c.run_grasp(gm, POSES[0], pickup=False, reorient_fork=True, dynamic=dynamic)
    forks[label] = fork
    runs = [mujoco_c.run_direction(gm, fork, DynamicTest.REORIENT, k, dynamic=DYNAMIC) for k in DIRECTIONS]
    _row(label, np.array([r.deformation for r in runs]))
  for iterations in args.iterations:
    runs, _ = warp_dynamic.run_direction_batch(
      wgm, [forks["C"]], DynamicTest.REORIENT, PROTOCOL, dynamic=DYNAMIC, device="cpu", directions=DIRECTIONS,
      iterations=iterations, sizes=SIZES,
    )
    _row(f"Warp, {iterations} iterations", np.array([runs[0][k].deformation for k in DIRECTIONS]))


if __name__ == "__main__":
  main()
