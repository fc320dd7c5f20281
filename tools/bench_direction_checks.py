"""Wall time of the direction batch's per-step checks against the step they check, on the GPU.

Every step of a dynamic-test direction batch checks each world's state (finite, the object not
torn apart, the fingers' loss clocks: warp_dynamic.DirectionChecks). This tool times, for the
300- and 2,000-node boxes of tools/bench_warp.py with the hand, fingers in contact, at --nworld
worlds (default 800: 50 grasps × 16 directions), each as one CUDA graph of --steps launches:

  * mjw.step alone, and the whole per-step sequence of the batch bench_warp times (controllers,
    contact sensing, events);
  * DirectionChecks.launch: one thread per (world, degree of freedom or node), then per world;
  * the same checks as one thread per world looping over its degrees of freedom and nodes (the
    form the batch had until this tool's change, kept here as the reference),

and prints each in ms per step and as a share of mjw.step. On --device cpu the figures are the
CPU's (a check that the tool runs, not a GPU figure).

  python tools/bench_direction_checks.py [--nworld 800] [--steps 50] [--objects box300 box2000] [--json PATH]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import pathlib
import sys
import tempfile
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import warp as wp  # noqa: E402

import mujoco_warp as mjw  # noqa: E402

from mjdefgrasp.backends import warp as warp_backend  # noqa: E402
from mjdefgrasp.backends import warp_dynamic  # noqa: E402
from mjdefgrasp.backends import warp_kernels as kernels  # noqa: E402
from mjdefgrasp.metrics.deformation import spread  # noqa: E402
from mjdefgrasp.protocol.config import ProtocolConfig  # noqa: E402


def _load_bench_warp():
  spec = importlib.util.spec_from_file_location("bench_warp", REPO / "tools" / "bench_warp.py")
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
  return module


@wp.kernel
def _per_world_checks_kernel(
  step: wp.array(dtype=int),
  timestep: float,
  grace: float,
  qpos: wp.array2d(dtype=float),
  qvel: wp.array2d(dtype=float),
  flexvert_xpos: wp.array2d(dtype=wp.vec3),
  vert_start: int,
  nvert: int,
  limit: float,
  finger_count: wp.array2d(dtype=int),
  done: wp.array(dtype=int),
  diverged: wp.array(dtype=int),
  lost_since: wp.array2d(dtype=float),
  loss_time: wp.array(dtype=float),
  end_step: wp.array(dtype=int),
  spread: wp.array(dtype=float),
):
  """The reference: object_spread_kernel and direction_events_kernel as they were, one thread
  per world with loops over its nodes and degrees of freedom, fused (one launch fewer)."""
  w = wp.tid()
  if done[w] != 0:
    return
  k = step[0]
  centre = wp.vec3(0.0)
  for i in range(nvert):
    centre += flexvert_xpos[w, vert_start + i]
  centre = centre / float(nvert)
  largest = float(0.0)
  for i in range(nvert):
    largest = wp.max(largest, wp.length(flexvert_xpos[w, vert_start + i] - centre))
  if largest > limit:
    done[w] = 1
    end_step[w] = k + 1
    spread[w] = largest
    diverged[w] = kernels.DIVERGED_TORN
    return
  finite = bool(True)
  for i in range(qpos.shape[1]):
    if not wp.isfinite(qpos[w, i]):
      finite = False
  for i in range(qvel.shape[1]):
    if not wp.isfinite(qvel[w, i]):
      finite = False
  if not finite:
    diverged[w] = kernels.DIVERGED_NONFINITE
    done[w] = 1
    end_step[w] = k + 1
    return
  t = float(k + 1) * timestep
  for f in range(2):
    if finger_count[w, f] > 0:
      lost_since[w, f] = wp.nan
    elif wp.isnan(lost_since[w, f]):
      lost_since[w, f] = t
    if not wp.isnan(lost_since[w, f]) and t - lost_since[w, f] > grace:
      loss_time[w] = lost_since[w, f]
      done[w] = 1
      end_step[w] = k + 1


def _seconds_per_step(run, *, calls: int, device: str, steps_per_call: int = 1) -> float:
  """Wall time per step [s] of run(), which takes steps_per_call steps: a CUDA graph of `calls`
  calls, launched once untimed, then timed; on the CPU a plain loop after one untimed call."""
  if device == "cuda":
    with wp.ScopedCapture() as capture:
      for _ in range(calls):
        run()
    wp.capture_launch(capture.graph)
    wp.synchronize()
    started = time.perf_counter()
    wp.capture_launch(capture.graph)
    wp.synchronize()
  else:
    run()
    started = time.perf_counter()
    for _ in range(calls):
      run()
  return (time.perf_counter() - started) / (calls * steps_per_call)


def bench_object(bench, name: str, counts, folder: pathlib.Path, *, nworld: int, steps: int, warmup: int, device: str) -> dict:
  wgm = warp_backend.prepare(bench.box_scene(counts, folder), ProtocolConfig())
  gm = wgm.grasp
  with wp.ScopedDevice(device):
    sizes = warp_backend.buffer_sizes(wgm.model, settled_contacts=wgm.settled_contacts)
    batch = bench.in_contact_batch(wgm, bench.grasp_poses(nworld, np.random.default_rng(nworld)), sizes, warmup=warmup)
    vert_start, nvert = int(wgm.model.flex_vertadr[gm.flex_id]), int(wgm.model.flex_vertnum[gm.flex_id])
    # no world may end while timed: every check then does its full work each step
    limit, grace, timestep = 1e6 * float(spread(gm.reference.nodes)), 1e6, float(wgm.model.opt.timestep)
    checks = warp_dynamic.DirectionChecks(
      nworld, nq=int(wgm.model.nq), nv=int(wgm.model.nv), vert_start=vert_start, nvert=nvert, spread_limit=limit,
      timestep=timestep, grace=grace,
    )
    step_counter = wp.zeros(1, dtype=int)
    outputs = dict(
      done=wp.zeros(nworld, dtype=int), diverged=wp.zeros(nworld, dtype=int),
      lost_since=wp.array(np.full((nworld, 2), np.nan, np.float32), dtype=float),
      loss_time=wp.zeros(nworld, dtype=float), end_step=wp.zeros(nworld, dtype=int), spread=wp.zeros(nworld, dtype=float),
    )
    count, d = batch.contacts["count"], batch.d

    def per_world() -> None:
      wp.launch(
        _per_world_checks_kernel, dim=nworld,
        inputs=[step_counter, timestep, grace, d.qpos, d.qvel, d.flexvert_xpos, vert_start, nvert, limit, count],
        outputs=list(outputs.values()),
      )

    per_step = {
      "mjw.step": _seconds_per_step(lambda: mjw.step(batch.m, d), calls=steps, device=device),
      # as bench_warp runs it: the pickup's divergence check every CHECK_EVERY steps of a chunk
      "batch step (bench_warp's)": _seconds_per_step(lambda: batch._chunk(steps), calls=1, steps_per_call=steps, device=device),
      "DirectionChecks.launch": _seconds_per_step(
        lambda: checks.launch(d, step_counter, count, **outputs), calls=steps, device=device),
      "per-world loops (reference)": _seconds_per_step(per_world, calls=steps, device=device),
    }
    ended = int(outputs["done"].numpy().sum())
  step_s = per_step["mjw.step"]
  print(f"{name} ({nvert} nodes, nq {wgm.model.nq}, nv {wgm.model.nv}), {nworld} worlds on {device}, {steps} steps:")
  for label, seconds in per_step.items():
    print(f"  {label:28s} {seconds * 1e3:8.3f} ms per step  {seconds / step_s:7.1%} of mjw.step")
  if ended:
    print(f"  ({ended} worlds ended during the check runs: their later checks were cheaper)")
  return dict(object=name, nodes=nvert, nq=int(wgm.model.nq), nv=int(wgm.model.nv), nworld=nworld, device=device,
              steps=steps, seconds_per_step=per_step, worlds_ended=ended)


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  bench = _load_bench_warp()
  parser.add_argument("--nworld", type=int, default=800, help="worlds (default: 50 grasps x 16 directions)")
  parser.add_argument("--steps", type=int, default=50, help="timed steps of each (one CUDA graph)")
  parser.add_argument("--warmup", type=int, default=50, help="batch steps before timing (fingers into contact)")
  parser.add_argument("--objects", nargs="+", default=list(bench.OBJECTS), choices=list(bench.OBJECTS))
  parser.add_argument("--device", default="cuda", choices=["cuda", "cpu"])
  parser.add_argument("--json", type=pathlib.Path, help="write the figures here")
  args = parser.parse_args()
  if args.nworld < 1 or args.steps < 1 or args.warmup < 0:
    bench._fail("--nworld and --steps must be >= 1, --warmup >= 0")
  if args.device == "cuda" and not warp_backend.cuda_available():
    bench._fail("no CUDA device: run on the GPU machine, or pass --device cpu")
  rows = []
  with tempfile.TemporaryDirectory() as tmp:
    for name in args.objects:
      rows.append(bench_object(bench, name, bench.OBJECTS[name], pathlib.Path(tmp) / name, nworld=args.nworld,
                               steps=args.steps, warmup=args.warmup, device=args.device))
  if args.device == "cuda":
    print(f"card: {wp.get_device('cuda').name}")
  if args.json:
    args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
  main()
