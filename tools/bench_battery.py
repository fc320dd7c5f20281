"""Wall time of the grasp battery on MuJoCo C, this machine: pickup alone and all four tests.

  python tools/bench_battery.py [--object prism] [--young 2e5] [--grasps 50] [--measure 2] [--jobs N] [--json PATH]

Runs `--measure` sampled grasps for real, one process per core (pickup; then the full battery),
and prints simulated seconds per wall second, the per-grasp wall time of each phase (squeeze +
pickup, each dynamic test's 16 directions) and the wall time for `--grasps` grasps: measured when
`--measure` equals `--grasps`, otherwise projected from the measured grasps (labelled as such).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import tempfile
import time

import numpy as np

from mjdefgrasp import Material
from mjdefgrasp.backends import mujoco_c
from mjdefgrasp.mesh.source import load_object
from mjdefgrasp.protocol.config import ProtocolConfig
from mjdefgrasp.protocol.directions import NUM_DIRECTIONS
from mjdefgrasp.protocol.dynamic import DynamicConfig, DynamicTest
from mjdefgrasp.scene.build import build_scene


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__)
  parser.add_argument("--object", default="prism")
  parser.add_argument("--young", type=float, default=2e5)
  parser.add_argument("--grasps", type=int, default=50, help="battery size to report")
  parser.add_argument("--measure", type=int, default=2, help="grasps actually simulated")
  parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
  parser.add_argument("--json", default=None)
  args = parser.parse_args()

  from mjdefgrasp.api import evaluate, grasp_candidates

  obj = load_object(args.object)
  grasps = grasp_candidates(obj, grasps=args.measure, friction=0.7, seed=0)
  figures: dict = {"object": args.object, "young": args.young, "nodes": obj.tet.num_nodes, "cores": args.jobs}

  # Phase shares from one grasp, single process.
  gm = mujoco_c.prepare(build_scene(obj, Material(young=args.young)), ProtocolConfig())
  phases = {}
  measured_directions = False
  for i in range(len(grasps)):
    started = time.perf_counter()
    result, fork_acc, fork_rot = mujoco_c.run_grasp(gm, grasps.poses[i], pickup=True, acceleration_fork=True, reorient_fork=True)
    phases.setdefault("squeeze+pickup+forks", []).append(time.perf_counter() - started)
    phases.setdefault("sim_seconds_pickup", []).append(result.sim_time)
    if fork_acc is None or fork_rot is None or measured_directions:
      continue
    measured_directions = True  # one grasp's directions suffice for the shares
    for test, fork in ((DynamicTest.REORIENT, fork_rot), (DynamicTest.LINEAR, fork_acc), (DynamicTest.ANGULAR, fork_acc)):
      started = time.perf_counter()
      sim = sum(mujoco_c.run_direction(gm, fork, test, k, dynamic=DynamicConfig()).sim_time for k in range(NUM_DIRECTIONS))
      phases.setdefault(test.value, []).append(time.perf_counter() - started)
      phases.setdefault(f"sim_seconds_{test.value}", []).append(sim)
  wall = {k: float(np.mean(v)) for k, v in phases.items() if not k.startswith("sim_")}
  sim = {k[len("sim_seconds_"):]: float(np.mean(v)) for k, v in phases.items() if k.startswith("sim_")}
  total = sum(wall.values())
  print(f"{args.object} ({obj.tet.num_nodes} nodes), E = {args.young:g} Pa, one grasp, one process:")
  for name, seconds in wall.items():
    print(f"  {name:22s} {seconds:7.1f} s wall  ({100 * seconds / total:4.1f} %)")
  sim_total = sum(sim.values())
  print(f"  simulated {sim_total:.2f} s in {total:.1f} s: {sim_total / total:.3f} simulated s per wall s")
  figures.update(one_grasp_phase_seconds=wall, one_grasp_sim_seconds=sim, sim_per_wall=sim_total / total)

  for label, tests in (("pickup", "pickup"), ("battery", "pickup,reorient,linear,angular")):
    with tempfile.TemporaryDirectory() as tmp:
      started = time.perf_counter()
      evaluate(args.object, young=args.young, grasps=grasps, tests=tests, out=pathlib.Path(tmp), jobs=args.jobs, progress=False)
      seconds = time.perf_counter() - started
    per_grasp = seconds / len(grasps)
    scaled = per_grasp * args.grasps
    kind = "measured" if len(grasps) == args.grasps else f"projected from {len(grasps)} measured"
    print(f"{label:8s}: {seconds:7.1f} s for {len(grasps)} grasps on {args.jobs} cores; {args.grasps} grasps: {scaled / 60:6.1f} min ({kind})")
    figures[f"{label}_seconds_measured"] = seconds
    figures[f"{label}_grasps_measured"] = len(grasps)
    figures[f"{label}_minutes_for_{args.grasps}"] = scaled / 60
  if args.json:
    pathlib.Path(args.json).write_text(json.dumps(figures, indent=2))


if __name__ == "__main__":
  main()
