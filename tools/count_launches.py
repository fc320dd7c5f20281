"""Kernel launches per step of the Warp backend's batch, by MuJoCo Warp stage.

A pickup batch of 50 worlds steps at about 12 ms per step on an H100 or H200 (README, Figures),
far from the card's throughput (a 150-world batch costs little more). One candidate bound is
the chain of kernels each step launches one after another: the constraint solver's loop and the
discrete integrator's M+K solve (a PCG loop) each run a handful of kernels per iteration. This tool
counts them. It steps the 312-node (or 2,000-node) box of tools/bench_warp.py with the hand,
fingers in contact, eagerly (no CUDA graph), with every `warp.launch` and `warp.launch_tiled`
counted by kernel and by the module that defines it, and prints launches per step, per module
and the most launched kernels, with MuJoCo Warp's solve loops as conditional loops (the default)
and as fixed loops of the cap (graph_conditional off).

On Warp's CPU device a conditional loop runs on the host until its condition clears, as a CUDA
conditional node would on the card; MuJoCo Warp runs the M+K solve's PCG as a conditional loop on
CUDA only, so on the CPU it runs all --iterations. The counts are launches, not time.

  python tools/count_launches.py [--device cpu] [--nworld 4] [--steps 10] [--tolerance 1e-4] [--iterations 100]
                                 [--efm-off k_product solve_where_used fused_product fused_prec]
"""

from __future__ import annotations

import argparse
import collections
import json
import pathlib
import sys
import tempfile

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tools")]

import bench_warp as bench  # noqa: E402  (the boxes every GPU tool shares)
import warp as wp  # noqa: E402
from bench_streams import in_contact_batch  # noqa: E402

from mjdefgrasp.backends import warp as warp_backend  # noqa: E402
from mjdefgrasp.backends import warp_efm  # noqa: E402
from mjdefgrasp.protocol.config import ProtocolConfig  # noqa: E402


def _fail(message: str) -> None:
  print(f"count_launches: {message}", file=sys.stderr)
  sys.exit(2)


class LaunchCounter:
  """Counts warp.launch and warp.launch_tiled calls by kernel while entered (MuJoCo Warp calls
  them through the `warp` module, so replacing the module's attributes sees every launch)."""

  def __init__(self):
    self.by_kernel: collections.Counter = collections.Counter()
    self.by_module: collections.Counter = collections.Counter()

  def _counted(self, launch):
    def counted(kernel, *args, **kwargs):
      # the Python function behind the kernel names it; a kernel built in a closure has a Warp
      # module of its own, so the function's module is what says which stage launched it
      func = getattr(kernel, "func", None)
      module = getattr(func, "__module__", "?")
      self.by_kernel[(module, getattr(func, "__qualname__", str(kernel)))] += 1
      self.by_module[module] += 1
      return launch(kernel, *args, **kwargs)

    return counted

  def __enter__(self):
    self._saved = wp.launch, wp.launch_tiled
    wp.launch, wp.launch_tiled = (self._counted(f) for f in self._saved)
    return self

  def __exit__(self, *exc):
    wp.launch, wp.launch_tiled = self._saved


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
  parser.add_argument("--object", default="box300", choices=list(bench.OBJECTS))
  parser.add_argument("--nworld", type=int, default=4)
  parser.add_argument("--steps", type=int, default=10, help="counted steps (after --warmup)")
  parser.add_argument("--warmup", type=int, default=10, help="steps before counting (fingers into contact)")
  parser.add_argument("--tolerance", type=float, default=1e-4, help="Warp solver tolerance")
  parser.add_argument("--iterations", type=int, default=100, help="Warp solver iteration cap")
  parser.add_argument("--top", type=int, default=12, help="kernels listed")
  parser.add_argument("--efm-off", nargs="+", default=[], choices=list(warp_efm.FORMS), metavar="FORM",
                      help="backends.warp_efm forms left out (MuJoCo Warp's own run there; all of them: its baseline)")
  parser.add_argument("--json", type=pathlib.Path, help="write the counts here")
  args = parser.parse_args()
  warp_efm.install(**warp_efm.forms_without(args.efm_off, base=dict.fromkeys(warp_efm.FORMS, True)))
  if min(args.nworld, args.steps, args.iterations, args.top) < 1 or args.warmup < 0 or not args.tolerance > 0:
    _fail("--nworld, --steps, --iterations and --top must be >= 1, --warmup >= 0, --tolerance > 0")
  for n in (args.steps, args.warmup):
    if n % warp_backend.CHECK_EVERY:
      _fail(f"--steps and --warmup must be multiples of {warp_backend.CHECK_EVERY}")
  if args.device == "cuda" and not warp_backend.cuda_available():
    _fail("no CUDA device: use --device cpu")
  rows = []
  with tempfile.TemporaryDirectory() as tmp, wp.ScopedDevice(args.device):
    wgm = warp_backend.prepare(bench.box_scene(bench.OBJECTS[args.object], pathlib.Path(tmp)), ProtocolConfig())
    for conditional in (True, False):
      batch = in_contact_batch(wgm, args.nworld, seed=0, warmup=args.warmup, tolerance=args.tolerance,
                               iterations=args.iterations, conditional=conditional)
      before = batch.solver.summary()["batch_solver_iterations"]
      with LaunchCounter() as counter:
        batch._chunk(args.steps)
      loop = (batch.solver.summary()["batch_solver_iterations"] - before) / args.steps
      total = sum(counter.by_kernel.values()) / args.steps
      form = "conditional solve loops" if conditional else f"fixed solve loops ({args.iterations})"
      print(f"{args.object}, {args.nworld} worlds on {args.device}, tolerance {args.tolerance:g}, cap {args.iterations}, {form},"
            f" warp_efm forms {'+'.join(f for f, on in warp_efm.installed().items() if on) or 'none'}:"
            f" {total:,.0f} kernel launches per step; the slowest world's constraint-solver iterations {loop:.1f} per step")
      for module, count in counter.by_module.most_common():
        print(f"  {count / args.steps:8.1f}  {module}")
      print("  most launched kernels:")
      for (module, kernel), count in counter.by_kernel.most_common(args.top):
        print(f"  {count / args.steps:8.1f}  {kernel} ({module})")
      rows.append(dict(object=args.object, nworld=args.nworld, device=args.device, tolerance=args.tolerance,
                       iterations=args.iterations, graph_conditional=conditional, launches_per_step=total,
                       warp_efm=warp_efm.installed(),
                       slowest_world_solver_iterations_per_step=loop,
                       by_module={m: c / args.steps for m, c in counter.by_module.items()},
                       by_kernel={f"{m}:{k}": c / args.steps for (m, k), c in counter.by_kernel.items()}))
  if args.json:
    args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
  main()
