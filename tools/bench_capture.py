"""What capturing a batch's chunks as graphs gains: a pickup batch with every step uncaptured
against the backend's default (warp.ChunkGraphs), on Warp's CPU device or on CUDA.

The Warp backend runs a batch's first chunk uncaptured (it loads the kernels) and every later
chunk as a graph: a CUDA graph on CUDA, Warp's recording of the launches on its CPU device, which
replays them without Python's per-launch cost. For the 312-node box of tools/bench_warp.py with
the hand, --grasps top-down grasps, the squeeze and a shortened pickup hold, this tool runs the
same pickup batch both ways after one run that loads every kernel, --repeats times each in
alternating order, and prints each run's wall time and world-steps/s, the median ratio, and
whether the two give identical results (statuses, metrics and features: graphs change a batch's
cost, not its result). It exits 1 if each way repeats its own results and the two differ. On CUDA
the batch does not repeat itself from run to run (the README's Determinism section), and the
tool says so instead.

  python tools/bench_capture.py [--device cpu|cuda] [--grasps 4] [--hold-time 0.2] [--timestep 0.002] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import sys
import tempfile
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tools")]

import bench_warp as bench  # noqa: E402  (the boxes and poses every GPU tool shares)
import warp as wp  # noqa: E402

from mjdefgrasp.backends import warp as warp_backend  # noqa: E402
from mjdefgrasp.protocol.config import ProtocolConfig  # noqa: E402
from mjdefgrasp.scene.build import SceneConfig  # noqa: E402

METRICS = ("stress_max", "deformation_max", "strain_energy", "squeeze_time", "gripper_distance_at_force",
           "gripper_force_at_force")


def _fail(message: str) -> None:
  print(f"bench_capture: {message}", file=sys.stderr)
  sys.exit(2)


def _signature(outcome) -> list[tuple]:
  """What a run gives, NaN-safe for equality: each grasp's status, metrics and features."""
  rows = []
  for r in outcome.results:
    values = [getattr(r, name) for name in METRICS] + [r.features[k] for k in sorted(r.features)]
    rows.append((r.status.value, *("nan" if isinstance(v, float) and np.isnan(v) else v for v in values)))
  return rows


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--device", default="cpu", choices=["cuda", "cpu"])
  parser.add_argument("--grasps", type=int, default=4, help="worlds of the batch (default 4)")
  parser.add_argument("--hold-time", type=float, default=0.2, help="pickup hold [s] (default 0.2; the protocol's is 5 s)")
  parser.add_argument("--timestep", type=bench.timestep_arg, default=0.002, help="step [s] (default 0.002; 'scene' = 1 ms)")
  parser.add_argument("--iterations", type=int, default=50, help="Warp solver iteration cap (default 50)")
  parser.add_argument("--tolerance", type=float, default=1e-4, help="Warp solver tolerance (default 1e-4)")
  parser.add_argument("--chunk-steps", type=int, default=50, help="steps per chunk (default 50, the battery's)")
  parser.add_argument("--repeats", type=int, default=2, help="timed runs each way (default 2)")
  parser.add_argument("--json", type=pathlib.Path, help="write the figures here")
  args = parser.parse_args()
  if min(args.grasps, args.iterations, args.repeats, args.chunk_steps) < 1 or not args.hold_time > 0 or not args.tolerance > 0:
    _fail("--grasps, --iterations, --repeats and --chunk-steps must be >= 1, --hold-time and --tolerance > 0")
  if args.chunk_steps % warp_backend.CHECK_EVERY:
    _fail(f"--chunk-steps must be a multiple of {warp_backend.CHECK_EVERY}")
  if args.device == "cuda" and not warp_backend.cuda_available():
    _fail("no CUDA device: use --device cpu")
  config = SceneConfig().with_timestep(args.timestep)
  protocol = ProtocolConfig()
  with tempfile.TemporaryDirectory() as tmp, wp.ScopedDevice(args.device):
    wgm = warp_backend.prepare(bench.box_scene(bench.OBJECTS["box300"], pathlib.Path(tmp), config=config), protocol)
    poses = bench.grasp_poses(args.grasps, np.random.default_rng(0))

    def run(capture: bool):
      wp.synchronize()
      started = time.perf_counter()
      outcome = warp_backend.simulate_pickup_batch(
        wgm, poses, protocol, device=args.device, chunk_steps=args.chunk_steps, capture_graph=capture,
        iterations=args.iterations, tolerance=args.tolerance, hold_time=args.hold_time,
      )
      wp.synchronize()
      return outcome, time.perf_counter() - started

    run(True)  # loads every kernel, so neither timed way pays for it
    walls = {False: [], True: []}
    signatures = {}
    for r in range(args.repeats):
      for capture in ((False, True) if r % 2 == 0 else (True, False)):
        outcome, wall = run(capture)
        walls[capture].append(wall)
        signatures.setdefault(capture, set()).add(repr(_signature(outcome)))
        rate = outcome.report.steps * args.grasps / wall
        print(f"  {'captured' if capture else 'uncaptured':10s} {wall:8.2f} s  {outcome.report.steps:,} steps  {rate:9,.0f} world-steps/s")
    same = len(signatures[False] | signatures[True]) == 1
    # a way whose own runs differ is not deterministic on this device, and then the two ways
    # cannot be told apart by their results; only two self-consistent ways that differ are a fault
    consistent = len(signatures[False]) == 1 and len(signatures[True]) == 1
    plain, captured = statistics.median(walls[False]), statistics.median(walls[True])
    card = wp.get_device(args.device).name if args.device == "cuda" else "Warp's CPU device"
    verdict = ("identical" if same else "DIFFERENT between the ways" if consistent else
               f"not repeatable: {len(signatures[False])} distinct of {args.repeats} uncaptured runs,"
               f" {len(signatures[True])} of {args.repeats} captured")
    print(f"box300, {args.grasps} grasps, step {1e3 * config.timestep:g} ms, hold {args.hold_time:g} s, cap {args.iterations},"
          f" chunks of {args.chunk_steps} on {card}: uncaptured {plain:.2f} s, captured {captured:.2f} s (medians of"
          f" {args.repeats}): {plain / captured:.2f} x; results {verdict}")
    if args.json:
      args.json.write_text(json.dumps(dict(
        device=args.device, card=card, grasps=args.grasps, timestep=config.timestep, hold_time=args.hold_time,
        iterations=args.iterations, tolerance=args.tolerance, chunk_steps=args.chunk_steps,
        uncaptured_seconds=walls[False], captured_seconds=walls[True], ratio=plain / captured, identical=same,
        repeatable=consistent,
      ), indent=2))
  if consistent and not same:
    sys.exit(1)


if __name__ == "__main__":
  main()
