"""Where a batch step's GPU time goes, and what MuJoCo Warp's `block_dim` settings change.

A 50-world pickup batch steps at about 9.5 ms per step (2 ms step, cap 50, H200; README, Figures)
and a batch of 8 × 50 worlds of one model costs little more than twice that: the card is far from
full. tools/count_launches.py counts the kernels a step launches; this tool times them. For the
312-node box of tools/bench_warp.py with the hand, fingers pressed on it, at each --nworld it

  * runs --steps of the batch's per-step sequence eagerly under Warp's CUDA activity timing
    (`warp.timing_begin`: an event pair around every launch, so each kernel's GPU time without
    the host's gaps) and prints the kernels that take most of the GPU time per step, against the wall time of the same steps captured as one CUDA graph: what the
    kernels' own work is, and what the chain of launches adds;
  * times that graph with MuJoCo Warp's `Model.block_dim` (the thread-block size of its tiled
    kernels, one block per world) at its defaults and with each --block-dim set, --repeats times
    in rotated orders (the state moves on under every timing; medians kept), and prints each
    set's step time against the defaults'.

A --block-dim set is NAME=VALUE[,NAME=VALUE...] over `mujoco_warp.BlockDim`'s fields, e.g.
`eff_pcg=256` or `eff_pcg=256,solve_LD_sparse_fused=256`. "defaults" runs MuJoCo Warp's own
effective-metric routines; with --efm backends.warp_efm's forms are timed as sets of their own
(block_dim defaults), added one at a time (through the backend's default to all of them), and
the kernel profile is repeated with the backend's default.

  python tools/profile_step.py [--nworld 50 336] [--timestep 0.002] [--iterations 50] [--block-dim eff_pcg=256 ...] [--efm] [--json PATH]
  python tools/profile_step.py --device cpu --nworld 2 --steps 10 --repeats 1 --block-dim eff_pcg=64   # a smoke run
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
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
from count_launches import LaunchCounter  # noqa: E402
from mujoco_warp._src import types as mjw_types  # noqa: E402

from mjdefgrasp.backends import warp as warp_backend  # noqa: E402
from mjdefgrasp.backends import warp_efm  # noqa: E402
from mjdefgrasp.protocol.config import ProtocolConfig  # noqa: E402
from mjdefgrasp.scene.build import SceneConfig  # noqa: E402

BLOCK_DIM_FIELDS = {f.name for f in dataclasses.fields(mjw_types.BlockDim)}


def _fail(message: str) -> None:
  print(f"profile_step: {message}", file=sys.stderr)
  sys.exit(2)


def block_dim_set(text: str) -> dict[str, int]:
  """A --block-dim value: NAME=VALUE[,NAME=VALUE...] over BlockDim's fields, VALUE a multiple of 32."""
  overrides = {}
  for item in text.split(","):
    name, _, value = item.partition("=")
    if name not in BLOCK_DIM_FIELDS:
      raise argparse.ArgumentTypeError(f"{name!r} is not a field of mujoco_warp BlockDim ({', '.join(sorted(BLOCK_DIM_FIELDS))})")
    try:
      threads = int(value)
    except ValueError:
      raise argparse.ArgumentTypeError(f"{item!r}: the value must be an integer") from None
    if threads < 32 or threads > 1024 or threads % 32:
      raise argparse.ArgumentTypeError(f"{item!r}: a block of 32 to 1,024 threads, a multiple of 32")
    overrides[name] = threads
  return overrides


# pseudo-sets: MuJoCo Warp's block_dim defaults with backends.warp_efm's forms installed, one added
# at a time: the backend's default (warp_efm.DEFAULT), then the one form it leaves out
EFM_DEFAULT = "warp_efm default (+fused_prec)"
EFM_FORMS = {
    "warp_efm k_product": dict(k_product=True, solve_where_used=False, fused_product=False, fused_prec=False),
    "warp_efm k_product+solve_where_used": dict(fused_product=False, fused_prec=False),
    EFM_DEFAULT: warp_efm.DEFAULT,
    "warp_efm all (+fused_product)": dict(fused_product=True),
}


def label(overrides: dict[str, int] | str) -> str:
  if isinstance(overrides, str):
    return overrides
  return ",".join(f"{k}={v}" for k, v in overrides.items()) or "defaults"


def install(overrides: dict[str, int] | str) -> None:
  if isinstance(overrides, str):
    warp_efm.install(**EFM_FORMS[overrides])
  else:
    warp_efm.restore()


def kernel_profile(batch, steps: int) -> tuple[dict, float]:
  """GPU time [ms] per step by kernel (Warp built-ins, copies and fills under one name) over
  `steps` eager steps, and the launches per step (CUDA activity timing; the device must be CUDA)."""
  with LaunchCounter() as counter:
    wp.synchronize()
    wp.timing_begin(cuda_filter=wp.TIMING_KERNEL | wp.TIMING_KERNEL_BUILTIN | wp.TIMING_MEMCPY | wp.TIMING_MEMSET)
    batch._chunk(steps)
    results = wp.timing_end()
  # Warp names a CUDA kernel by its function, a closure's by a hash: no reliable module of each
  by_kernel: collections.Counter = collections.Counter()
  for result in results:
    name = result.name.removeprefix("forward kernel ") if result.filter == wp.TIMING_KERNEL else "Warp built-ins, copies, fills"
    by_kernel[name] += result.elapsed / steps
  return dict(by_kernel), sum(counter.by_kernel.values()) / steps


def captured(batch, steps: int):
  with wp.ScopedCapture() as capture:
    batch._chunk(steps)
  return capture.graph


def timed(graph) -> float:
  wp.synchronize()
  started = time.perf_counter()
  wp.capture_launch(graph)
  wp.synchronize()
  return time.perf_counter() - started


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--device", default="cuda", choices=["cuda", "cpu"])
  parser.add_argument("--nworld", type=int, nargs="+", default=[50, 336], help="batch sizes (default 50: pickup; 336: a direction batch)")
  parser.add_argument("--timestep", type=bench.timestep_arg, default=0.002, help="step [s] (default 0.002; 'scene' = 1 ms)")
  parser.add_argument("--tolerance", type=float, default=1e-4, help="Warp solver tolerance (default 1e-4)")
  parser.add_argument("--iterations", type=int, default=50, help="Warp solver iteration cap (default 50)")
  parser.add_argument("--steps", type=int, default=20, help="steps profiled and in each timed graph (default 20)")
  parser.add_argument("--warmup", type=int, default=20, help="steps before anything is measured (fingers into contact)")
  parser.add_argument("--repeats", type=int, default=3, help="timings of each block_dim set, rotated orders (median kept)")
  parser.add_argument("--top", type=int, default=15, help="kernels listed (default 15)")
  parser.add_argument("--block-dim", type=block_dim_set, nargs="*", default=[], metavar="NAME=VALUE[,...]",
                      help="block_dim sets timed against MuJoCo Warp's defaults")
  parser.add_argument("--efm", action="store_true",
                      help="also time the step with backends.warp_efm's forms added one at a time, and profile it with all")
  parser.add_argument("--json", type=pathlib.Path, help="write the figures here")
  args = parser.parse_args()
  if min(min(args.nworld), args.steps, args.repeats, args.iterations, args.top) < 1 or args.warmup < 0 or not args.tolerance > 0:
    _fail("--nworld, --steps, --repeats, --iterations and --top must be >= 1, --warmup >= 0, --tolerance > 0")
  for n in (args.steps, args.warmup):
    if n % warp_backend.CHECK_EVERY:
      _fail(f"--steps and --warmup must be multiples of {warp_backend.CHECK_EVERY}")
  if args.device == "cuda" and not warp_backend.cuda_available():
    _fail("no CUDA device: use --device cpu for a smoke run")
  config = SceneConfig().with_timestep(args.timestep)
  rows = []
  with tempfile.TemporaryDirectory() as tmp, wp.ScopedDevice(args.device):
    wgm = warp_backend.prepare(bench.box_scene(bench.OBJECTS["box300"], pathlib.Path(tmp), config=config), ProtocolConfig())
    sizes = warp_backend.buffer_sizes(wgm.model, settled_contacts=wgm.settled_contacts)
    for nworld in args.nworld:
      batch = bench.in_contact_batch(wgm, bench.grasp_poses(nworld, np.random.default_rng(0)), sizes, warmup=args.warmup,
                                     tolerance=args.tolerance, iterations=args.iterations)
      overflow = int(np.bitwise_or.reduce(batch.d.overflow.numpy()))
      if overflow & warp_backend.BUFFER_OVERFLOWS:
        _fail(f"buffer overflow {overflow:#x} in the warm-up at {nworld} worlds: this tool does not re-run")
      head = (f"box300, {nworld} worlds on {args.device}, step {1e3 * config.timestep:g} ms, tolerance {args.tolerance:g},"
              f" cap {args.iterations}, {args.steps} steps")
      # the solve's size after the warm-up: what every iteration's kernels work through per world
      nefc = batch.d.nefc.numpy()
      ncon = int(batch.d.nacon.numpy()[0]) / nworld
      print(f"{head}: after the warm-up {ncon:.1f} contacts and {nefc.mean():.0f} constraint rows per world"
            f" (most {nefc.max()}), nv {batch.m.nv}")
      row = dict(nworld=nworld, timestep=config.timestep, tolerance=args.tolerance, iterations=args.iterations, steps=args.steps,
                 contacts_per_world=ncon, constraint_rows_mean=float(nefc.mean()), constraint_rows_max=int(nefc.max()))
      defaults = dataclasses.replace(batch.m.block_dim)
      sets = [{}] + list(args.block_dim) + (list(EFM_FORMS) if args.efm else [])
      graphs = []
      for overrides in sets:
        install(overrides)
        batch.m.block_dim = dataclasses.replace(defaults, **({} if isinstance(overrides, str) else overrides))
        batch._chunk(warp_backend.CHECK_EVERY)  # loads (compiles) the set's kernel variants before a capture
        wp.synchronize()
        graphs.append(captured(batch, args.steps) if args.device == "cuda" else None)
      warp_efm.restore()
      batch.m.block_dim = defaults
      if args.device == "cuda":
        # what a batch's host loop pays before its graph replays: its first chunk runs eagerly
        # (every kernel loaded) and the next one is captured
        wp.synchronize()
        started = time.perf_counter()
        batch._chunk(args.steps)
        wp.synchronize()
        eager = time.perf_counter() - started
        started = time.perf_counter()
        graph = captured(batch, args.steps)
        capture = time.perf_counter() - started
        replay = timed(graph)
        del graph
        print(f"{head}: eager {eager:.3f} s, capture {capture:.3f} s, the graph {replay:.3f} s")
        row.update(eager_seconds=eager, capture_seconds=capture, replay_seconds=replay)
      if args.device == "cuda":
        by_kernel, launches = kernel_profile(batch, args.steps)
        gpu = sum(by_kernel.values())
        samples = {label(o): [] for o in sets}
        for r in range(args.repeats):
          for k in range(len(sets)):
            i = (k + r) % len(sets)
            samples[label(sets[i])].append(1e3 * timed(graphs[i]) / args.steps)
        step_ms = {name: statistics.median(v) for name, v in samples.items()}
        print(f"{head}: {launches:,.0f} launches per step; kernels' GPU time {gpu:.2f} ms per step (eager, event-timed),"
              f" the captured graph {step_ms['defaults']:.2f} ms per step: {100 * gpu / step_ms['defaults']:.0f} % of it kernel work")
        print("  kernels with the most GPU time:")
        for name, ms in sorted(by_kernel.items(), key=lambda kv: -kv[1])[: args.top]:
          print(f"  {ms:8.3f} ms  {100 * ms / gpu:5.1f} %  {name}")
        if args.efm:
          install(EFM_DEFAULT)
          efm_kernels, efm_launches = kernel_profile(batch, args.steps)
          warp_efm.restore()
          efm_gpu = sum(efm_kernels.values())
          print(f"  with warp_efm's default forms: {efm_launches:,.0f} launches per step, kernels' GPU time {efm_gpu:.2f} ms per step; the most:")
          for name, ms in sorted(efm_kernels.items(), key=lambda kv: -kv[1])[: args.top]:
            print(f"  {ms:8.3f} ms  {100 * ms / efm_gpu:5.1f} %  {name}")
          row.update(efm_kernel_gpu_ms_per_step=efm_gpu, efm_by_kernel=dict(sorted(efm_kernels.items(), key=lambda kv: -kv[1])[: 4 * args.top]))
        print(f"  block_dim sets, graph of {args.steps} steps, median of {args.repeats} in rotated orders:")
        for name, ms in step_ms.items():
          print(f"  {ms:8.2f} ms per step  {step_ms['defaults'] / ms:5.2f} x the defaults'  {name}"
                f"  (timings {', '.join(f'{v:.2f}' for v in samples[name])})")
        row.update(launches_per_step=launches, kernel_gpu_ms_per_step=gpu, graph_ms_per_step=step_ms, samples=samples,
                   by_kernel=dict(sorted(by_kernel.items(), key=lambda kv: -kv[1])[: 4 * args.top]))
      else:
        print(f"{head}: every block_dim set stepped on the CPU device (timings need CUDA)")
      row.update(block_dim_defaults=dataclasses.asdict(defaults), block_dim_sets=[label(o) for o in sets])
      rows.append(row)
      del batch, graphs
  if args.device == "cuda":
    print(f"card: {wp.get_device('cuda').name}")
  if args.json:
    args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
  main()
