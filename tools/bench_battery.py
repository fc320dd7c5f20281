"""Wall time of the grasp battery on MuJoCo C, this machine: pickup alone and all four tests.

  python tools/bench_battery.py [--object prism] [--young 2e5] [--grasps 50] [--measure 2] [--jobs N]
                                [--phases-only] [--json PATH]

Runs `--measure` sampled grasps for real, one process per core (pickup; then the full battery),
and prints simulated seconds per wall second, the per-grasp wall time of each phase (squeeze +
pickup, each dynamic test's 16 directions) with the share of it spent inside mj_step (the rest is
the host side: controllers, contact sensing, recording), and the wall time for `--grasps` grasps:
measured when `--measure` equals `--grasps`, otherwise projected from the measured grasps
(labelled as such). `--phases-only` stops after the one-process phase shares.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import tempfile
import time

import mujoco
import numpy as np

from mjdefgrasp import Material
from mjdefgrasp.backends import mujoco_c
from mjdefgrasp.mesh.source import load_object
from mjdefgrasp.protocol.config import ProtocolConfig
from mjdefgrasp.protocol.directions import NUM_DIRECTIONS
from mjdefgrasp.protocol.dynamic import DynamicConfig, DynamicTest
from mjdefgrasp.scene.build import build_scene


class _StepClock:
  """Wall time spent inside mujoco.mj_step while active (the backend looks mj_step up on the
  module at each call, so wrapping the module attribute sees every step)."""

  def __init__(self):
    self.seconds = 0.0
    self._step = mujoco.mj_step

  def __enter__(self):
    def timed(model, data, *rest):
      started = time.perf_counter()
      try:
        return self._step(model, data, *rest)
      finally:
        self.seconds += time.perf_counter() - started

    mujoco.mj_step = timed
    return self

  def __exit__(self, *exc):
    mujoco.mj_step = self._step
    return False


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__)
  parser.add_argument("--object", default="prism")
  parser.add_argument("--young", type=float, default=2e5)
  parser.add_argument("--grasps", type=int, default=50, help="battery size to report")
  parser.add_argument("--measure", type=int, default=2, help="grasps actually simulated")
  parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
  parser.add_argument("--phases-only", action="store_true", help="only the one-process phase shares")
  parser.add_argument("--json", default=None)
  args = parser.parse_args()

  from mjdefgrasp.api import evaluate, grasp_candidates

  obj = load_object(args.object)
  grasps = grasp_candidates(obj, grasps=args.measure, friction=0.7, seed=0)
  figures: dict = {"object": args.object, "young": args.young, "nodes": obj.tet.num_nodes, "cores": args.jobs}

  # Phase shares from one grasp, single process.
  gm = mujoco_c.prepare(build_scene(obj, Material(young=args.young)), ProtocolConfig())
  phases, in_step = {}, {}
  measured_directions = False
  for i in range(len(grasps)):
    started = time.perf_counter()
    with _StepClock() as clock:
      result, fork_acc, fork_rot = mujoco_c.run_grasp(gm, grasps.poses[i], pickup=True, acceleration_fork=True, reorient_fork=True)
    phases.setdefault("squeeze+pickup+forks", []).append(time.perf_counter() - started)
    in_step.setdefault("squeeze+pickup+forks", []).append(clock.seconds)
    phases.setdefault("sim_seconds_pickup", []).append(result.sim_time)
    if fork_acc is None or fork_rot is None or measured_directions:
      continue
    measured_directions = True  # one grasp's directions suffice for the shares
    for test, fork in ((DynamicTest.REORIENT, fork_rot), (DynamicTest.LINEAR, fork_acc), (DynamicTest.ANGULAR, fork_acc)):
      started = time.perf_counter()
      with _StepClock() as clock:
        sim = sum(mujoco_c.run_direction(gm, fork, test, k, dynamic=DynamicConfig()).sim_time for k in range(NUM_DIRECTIONS))
      phases.setdefault(test.value, []).append(time.perf_counter() - started)
      in_step.setdefault(test.value, []).append(clock.seconds)
      phases.setdefault(f"sim_seconds_{test.value}", []).append(sim)
  wall = {k: float(np.mean(v)) for k, v in phases.items() if not k.startswith("sim_")}
  stepping = {k: float(np.mean(v)) for k, v in in_step.items()}
  sim = {k[len("sim_seconds_"):]: float(np.mean(v)) for k, v in phases.items() if k.startswith("sim_")}
  total = sum(wall.values())
  print(f"{args.object} ({obj.tet.num_nodes} nodes), E = {args.young:g} Pa, one grasp, one process:")
  for name, seconds in wall.items():
    print(f"  {name:22s} {seconds:7.1f} s wall  ({100 * seconds / total:4.1f} %), {100 * stepping[name] / seconds:4.1f} % of it in mj_step")
  sim_total = sum(sim.values())
  step_total = sum(stepping.values())
  print(f"  simulated {sim_total:.2f} s in {total:.1f} s: {sim_total / total:.3f} simulated s per wall s;"
        f" {100 * step_total / total:.1f} % in mj_step, {total - step_total:.1f} s on the host side")
  figures.update(
    one_grasp_phase_seconds=wall, one_grasp_mj_step_seconds=stepping, one_grasp_sim_seconds=sim, sim_per_wall=sim_total / total,
  )
  whole_runs = () if args.phases_only else (("pickup", "pickup"), ("battery", "pickup,reorient,linear,angular"))
  for label, tests in whole_runs:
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
