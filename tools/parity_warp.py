"""Parity of the Warp backend with MuJoCo C on the same grasps, through `mjdefgrasp.evaluate`.

Runs one (object, E) with the same grasp set on both backends and prints the issue's criteria:
the share of grasps with the same `pickup_success` (goal ≥ 95 %) and the median relative
difference of the continuous metrics and features over the grasps both backends evaluated (goal
≤ 10 %), per column and over all columns.

Usage (GPU machine; --device cpu for a functional check on any machine):
  PYTHONPATH=. python tools/parity_warp.py [--object prism] [--young 2e5] [--grasps 50]
      [--tests pickup] [--device cuda] [--jobs N] [--json out.json]
      [--iterations N] [--hold-time S]     (a low cap and short hold: a quick CPU check)
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import tempfile
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mjdefgrasp.api import evaluate  # noqa: E402
from mjdefgrasp.dataset import schema  # noqa: E402
from mjdefgrasp.protocol.config import PickupConfig, ProtocolConfig  # noqa: E402
from mjdefgrasp.scene.build import SceneConfig  # noqa: E402

GOAL_SAME_SUCCESS = 0.95
GOAL_MEDIAN_RELATIVE = 0.10
# Relative differences of values this close to zero are meaningless (a contact-free edge distance,
# say); the floor is per column: this fraction of the column's median magnitude.
FLOOR_FRACTION = 1e-3


def relative_differences(c: np.ndarray, w: np.ndarray) -> np.ndarray:
  """|c − w| / max(|c|, |w|, floor) where both are finite, floor from the column's magnitude."""
  both = np.isfinite(c) & np.isfinite(w)
  if not np.any(both):
    return np.zeros(0)
  floor = max(FLOOR_FRACTION * float(np.median(np.abs(c[both]))), 1e-12)
  return np.abs(c[both] - w[both]) / np.maximum(np.maximum(np.abs(c[both]), np.abs(w[both])), floor)


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--object", default="prism")
  parser.add_argument("--young", type=float, default=2e5)
  parser.add_argument("--grasps", type=int, default=50)
  parser.add_argument("--tests", default="pickup", help="tests of both runs (default pickup)")
  parser.add_argument("--device", default="cuda", choices=["cuda", "cpu"])
  parser.add_argument("--jobs", type=int, default=os.cpu_count(), help="MuJoCo C worker processes")
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--json", type=pathlib.Path)
  parser.add_argument("--iterations", type=int, default=None,
                      help="solver iteration cap of both runs (default: the scene's; a low cap for CPU checks)")
  parser.add_argument("--hold-time", type=float, default=None, help="pickup hold [s] (default: the paper's)")
  args = parser.parse_args()

  folder = pathlib.Path(tempfile.mkdtemp(prefix="parity-"))
  common = dict(young=args.young, grasps=args.grasps, tests=args.tests, seed=args.seed, progress=True)
  if args.iterations is not None:
    common["scene_config"] = SceneConfig(iterations=args.iterations)
  if args.hold_time is not None:
    common["protocol"] = ProtocolConfig(pickup=PickupConfig(hold_time=args.hold_time))
  started = time.perf_counter()
  c = evaluate(args.object, out=folder / "c", backend="mujoco", jobs=args.jobs, **common)
  c_wall = time.perf_counter() - started
  started = time.perf_counter()
  w = evaluate(args.object, out=folder / "w", backend="warp", device=args.device, **common)
  w_wall = time.perf_counter() - started

  same_status = float(np.mean(c.status.to_numpy() == w.status.to_numpy()))
  cs, ws = c.pickup_success.to_numpy(dtype=float), w.pickup_success.to_numpy(dtype=float)
  same_success = float(np.mean((cs == ws) | (np.isnan(cs) & np.isnan(ws))))
  columns = [name for name in schema.METRIC_COLUMNS + schema.FEATURE_COLUMNS if name != "pickup_success"]
  per_column, pooled = {}, []
  for name in columns:
    diffs = relative_differences(c[name].to_numpy(dtype=float), w[name].to_numpy(dtype=float))
    if len(diffs):
      per_column[name] = dict(median=float(np.median(diffs)), grasps=int(len(diffs)))
      pooled.append(diffs)
  overall = float(np.median(np.concatenate(pooled))) if pooled else float("nan")

  print(f"\n{args.object} E={args.young:g} Pa, {args.grasps} grasps, tests {args.tests}, Warp on {args.device}")
  print(f"  wall: MuJoCo C {c_wall:.1f} s on {args.jobs} processes, Warp {w_wall:.1f} s")
  print(f"  same status {100 * same_status:.0f} %, same pickup_success {100 * same_success:.0f} % (goal >= {100 * GOAL_SAME_SUCCESS:.0f} %)")
  for name, row in per_column.items():
    print(f"    {name:28s} median relative difference {100 * row['median']:6.2f} % over {row['grasps']} grasps")
  print(f"  all columns: median relative difference {100 * overall:.2f} % (goal <= {100 * GOAL_MEDIAN_RELATIVE:.0f} %)")
  if args.json:
    args.json.write_text(json.dumps(dict(
      object=args.object, young=args.young, grasps=args.grasps, tests=args.tests, device=args.device,
      c_wall_s=c_wall, warp_wall_s=w_wall, same_status=same_status, same_pickup_success=same_success,
      per_column=per_column, median_relative=overall,
    ), indent=2))
    print(f"wrote {args.json}")


if __name__ == "__main__":
  main()
