"""Do the turning tests' direction batches overflow their contact buffers, and at which sizes?

For one grasp fork (MuJoCo C) of a box, runs each asked test's 16-direction batch on Warp once per
start: `settled` (buffers sized from the settled object's contacts, warp.buffer_sizes) and
`turning` (warp_dynamic.direction_sizes, the backend's default), and prints the overflow re-runs,
the sizes each start began and ended with, the steps and the wall time. An overflow re-runs the
whole batch, so a start that overflows pays the batch again.

Usage (any machine; Warp's CPU device by default):
  PYTHONPATH=. python tools/turning_buffers.py [--object testbox|box300] [--tests angular reorient]
      [--starts settled turning] [--device cpu|cuda] [--iterations 50] [--tolerance 1e-4]
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import tempfile
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tools"))

from bench_warp import OBJECTS, box_scene, grasp_poses  # noqa: E402
from mjdefgrasp.backends import mujoco_c  # noqa: E402
from mjdefgrasp.backends import warp as warp_backend  # noqa: E402
from mjdefgrasp.backends import warp_dynamic  # noqa: E402
from mjdefgrasp.protocol.config import ProtocolConfig  # noqa: E402
from mjdefgrasp.protocol.dynamic import DynamicConfig, DynamicTest  # noqa: E402

TESTS = {"angular": DynamicTest.ANGULAR, "reorient": DynamicTest.REORIENT, "linear": DynamicTest.LINEAR}


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--object", default="testbox", choices=["testbox", *OBJECTS],
                      help="testbox: the tests' 36-node box, grasp, short protocol and fork delay; else a benchmark box")
  parser.add_argument("--tests", nargs="+", default=["angular"], choices=list(TESTS))
  parser.add_argument("--starts", nargs="+", default=["settled", "turning"], choices=["settled", "turning"])
  parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
  parser.add_argument("--iterations", type=int, default=50, help="solver iteration cap (a low cap keeps the CPU device quick)")
  parser.add_argument("--tolerance", type=float, default=1e-4)
  parser.add_argument("--seed", type=int, default=7)
  args = parser.parse_args()

  folder = pathlib.Path(tempfile.mkdtemp())
  if args.object == "testbox":  # exactly what tests/test_backend_warp_dynamic.py runs
    sys.path.insert(0, str(REPO / "tests"))
    from test_backend_warp import POSES, PROTOCOL, box_object
    from test_backend_warp_dynamic import DYNAMIC

    from mjdefgrasp.material import Material
    from mjdefgrasp.scene.build import build_scene

    scene, protocol, dynamic, poses = build_scene(box_object(folder), Material(young=2e5)), PROTOCOL, DYNAMIC, POSES[:1]
  else:
    scene, protocol, dynamic = box_scene(OBJECTS[args.object], folder), ProtocolConfig(), DynamicConfig()
    poses = grasp_poses(16, np.random.default_rng(args.seed))
  wgm = warp_backend.prepare(scene, protocol)
  settled = warp_backend.buffer_sizes(wgm.model, settled_contacts=wgm.settled_contacts)
  print(f"{args.object}: {scene.object.tet.num_nodes} nodes, {wgm.settled_contacts} settled contacts; settled sizes {settled}")
  for name in args.tests:
    test = TESTS[name]
    fork = None
    for pose in poses:  # the first grasp that gets a fork
      _, acceleration_fork, reorient_fork = mujoco_c.run_grasp(
        wgm.grasp, pose, pickup=True, acceleration_fork=test is not DynamicTest.REORIENT,
        reorient_fork=test is DynamicTest.REORIENT, dynamic=dynamic,
      )
      fork = reorient_fork if test is DynamicTest.REORIENT else acceleration_fork
      if fork is not None:
        break
    if fork is None:
      sys.exit(f"turning_buffers: no grasp of {args.object} gave a {name} fork")
    for start in args.starts:
      sizes = settled if start == "settled" else warp_dynamic.direction_sizes(wgm, test)
      started = time.perf_counter()
      _, report = warp_dynamic.run_direction_batch(
        wgm, [fork], test, protocol, dynamic=dynamic, device=args.device, sizes=sizes,
        iterations=args.iterations, tolerance=args.tolerance,
      )
      print(f"  {name:8s} start {start:8s}: {report.nworld} worlds, {report.steps} steps, overflow re-runs {len(report.reruns)}"
            f" (bits {[hex(b) for b in report.reruns]}); began nconmax {sizes.nconmax} nccdmax {sizes.nccdmax},"
            f" ended nconmax {report.sizes.nconmax} nccdmax {report.sizes.nccdmax}; {time.perf_counter() - started:.0f} s", flush=True)


if __name__ == "__main__":
  main()
