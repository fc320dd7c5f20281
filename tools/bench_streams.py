"""Do batches on separate CUDA streams step side by side? The question behind moduli_per_call.

Several (object, E) batteries can share one card only as separate batches (flex stiffness is per
model in MuJoCo Warp), so they gain only if the card runs their steps at once. Three pickup
batteries at once, through warp.run_concurrently, measured 0.85-0.91 × the throughput of running
them in turn (README, Figures). This tool takes the battery out of the question: for the 312-node
box of tools/bench_warp.py with the hand, fingers in contact, it builds --batches batches of
--nworld worlds, captures --steps of each batch's per-step sequence as a CUDA graph (on that
batch's own stream), and times

  * each batch alone;
  * the batches in turn (each graph launched, then waited for);
  * the batches at once: every graph launched on its own stream, then all waited for;
  * the batches at once with the host loop's pattern: --rounds rounds of one graph per batch, each
    batch's next launch after a read of its flags on its own stream (warp.read_on_stream), as
    run_concurrently interleaves its loops;
  * one batch of --batches × --nworld worlds (what a shared model would allow),
  * with --loops N, the batches' own host loops (warp.pickup_batch_steps from the grasps' start,
    its first chunk eager and then a captured graph per chunk, each chunk's flags read on the
    loop's stream) for N chunks of --loop-chunk-steps: one after another, each loop alone on the
    device's stream as `drive` runs it, against interleaved by warp.run_concurrently, a stream
    each, as the batteries of one `evaluate` call run (fresh batches for every timing),

each with MuJoCo Warp's solver loop as a CUDA conditional node (its default) and, with
--unconditional too, as a fixed loop of the iteration cap (graph_conditional off). It prints wall
times and each form's throughput against the batches in turn. Every timed run moves the batches'
state on, and a step's cost follows the state, so the three side-by-side forms are timed
--repeats times in rotated orders and their medians compared (each timing is printed too).
--moduli gives the batches different Young's moduli, as a battery's units have (the one big
batch is then left out).

  python tools/bench_streams.py [--batches 3] [--moduli 2e4 2e5 2e6] [--nworld 50] [--steps 50] [--iterations 100] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import tempfile
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tools")]

import bench_warp as bench  # noqa: E402  (the boxes, poses and in-contact batch every GPU tool shares)
import warp as wp  # noqa: E402

from mjdefgrasp.backends import warp as warp_backend  # noqa: E402
from mjdefgrasp.protocol.config import ProtocolConfig  # noqa: E402


def _fail(message: str) -> None:
  print(f"bench_streams: {message}", file=sys.stderr)
  sys.exit(2)


def in_contact_batch(wgm, nworld: int, *, seed: int, warmup: int, tolerance: float, iterations: int, conditional: bool):
  """bench_warp.in_contact_batch of `nworld` of its top-down grasps, refused if its buffers overflowed."""
  sizes = warp_backend.buffer_sizes(wgm.model, settled_contacts=wgm.settled_contacts)
  batch = bench.in_contact_batch(wgm, bench.grasp_poses(nworld, np.random.default_rng(seed)), sizes, warmup=warmup,
                                 tolerance=tolerance, iterations=iterations, graph_conditional=conditional)
  overflow = int(np.bitwise_or.reduce(batch.d.overflow.numpy()))
  if overflow & warp_backend.BUFFER_OVERFLOWS:
    raise RuntimeError(f"buffer overflow {overflow} in the warm-up: this tool does not re-run")
  return batch


def captured(batch, stream, steps: int):
  with wp.ScopedStream(stream), wp.ScopedCapture(stream=stream) as capture:
    batch._chunk(steps)
  return capture.graph


def timed(run) -> float:
  """Wall time [s] of run() after one untimed call (every graph launched once before)."""
  run()
  wp.synchronize()
  started = time.perf_counter()
  run()
  wp.synchronize()
  return time.perf_counter() - started


def measure(units: list, *, nworld: int, steps: int, rounds: int, repeats: int, warmup: int, tolerance: float,
            iterations: int, conditional: bool) -> tuple[dict, dict]:
  batches = len(units)
  streams = [wp.Stream(wp.get_device()) for _ in range(batches)]
  group = [in_contact_batch(wgm, nworld, seed=k, warmup=warmup, tolerance=tolerance, iterations=iterations,
                            conditional=conditional) for k, wgm in enumerate(units)]
  graphs = [captured(b, s, steps) for b, s in zip(group, streams)]
  one_round = max(1, steps // rounds)
  short = [captured(b, s, one_round) for b, s in zip(group, streams)]

  def in_turn():
    for graph, stream in zip(graphs, streams):
      wp.capture_launch(graph, stream=stream)
      wp.synchronize_stream(stream)

  def at_once():
    for graph, stream in zip(graphs, streams):
      wp.capture_launch(graph, stream=stream)

  def host_loop():
    for _ in range(rounds):
      for batch, graph, stream in zip(group, short, streams):
        with wp.ScopedStream(stream):
          warp_backend.read_on_stream(batch.d.overflow)
          wp.capture_launch(graph, stream=stream)

  seconds = {
    f"batch {k} alone": timed(lambda k=k: (wp.capture_launch(graphs[k], stream=streams[k]), wp.synchronize_stream(streams[k])))
    for k in range(batches)
  }
  # A step's cost follows the state (contacts, solver iterations), which moves on with every timed
  # run: each form is timed once in each position of a rotated order, and its median kept.
  forms = {"in turn": in_turn, "at once, a stream each": at_once, "at once, host-loop pattern": host_loop}
  scale = {"at once, host-loop pattern": steps / (rounds * one_round)}
  names = list(forms)
  samples = {name: [] for name in names}
  for r in range(repeats):
    for name in names[r % len(names):] + names[: r % len(names)]:
      samples[name].append(timed(forms[name]) * scale.get(name, 1.0))
  seconds.update({name: float(np.median(values)) for name, values in samples.items()})
  if len({id(u) for u in units}) > 1:
    return seconds, samples  # one batch of several moduli cannot exist (flex stiffness is per model)
  big = in_contact_batch(units[0], batches * nworld, seed=batches, warmup=warmup, tolerance=tolerance,
                         iterations=iterations, conditional=conditional)
  big_graph = captured(big, streams[0], steps)
  seconds[f"one batch of {batches * nworld} worlds"] = timed(
    lambda: (wp.capture_launch(big_graph, stream=streams[0]), wp.synchronize_stream(streams[0])))
  return seconds, samples


def _first_chunks(loop, chunks: int):
  """The first `chunks` turns of a host loop (it yields after launching each chunk), then closed."""
  for _ in range(chunks):
    try:
      next(loop)
    except StopIteration:
      return
    yield
  loop.close()


def measure_loops(units: list, *, nworld: int, chunks: int, chunk_steps: int, repeats: int, tolerance: float,
                  iterations: int, device: str = "cuda") -> tuple[dict, dict]:
  """Wall times [s] of the batches' pickup host loops for `chunks` chunks: in turn, and interleaved
  by warp.run_concurrently (medians over `repeats` timings of each, in alternating order)."""
  def loops():
    return [
      _first_chunks(warp_backend.pickup_batch_steps(
        wgm, bench.grasp_poses(nworld, np.random.default_rng(k)), ProtocolConfig(), device=device,
        chunk_steps=chunk_steps, tolerance=tolerance, iterations=iterations), chunks)
      for k, wgm in enumerate(units)
    ]

  def in_turn():
    for loop in loops():
      warp_backend.run_concurrently([loop], device=device)

  def interleaved():
    warp_backend.run_concurrently(loops(), device=device)

  forms = {"loops in turn": in_turn, "loops interleaved": interleaved}
  names = list(forms)
  samples = {name: [] for name in names}
  for r in range(repeats):
    for name in names[r % 2:] + names[: r % 2]:
      wp.synchronize()
      started = time.perf_counter()
      forms[name]()
      wp.synchronize()
      samples[name].append(time.perf_counter() - started)
  return {name: float(np.median(v)) for name, v in samples.items()}, samples


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--batches", type=int, default=3, help="batches side by side (default 3)")
  parser.add_argument("--moduli", type=float, nargs="+", default=[2e5],
                      help="Young's moduli [Pa] of the batches, in turn (default 2e5 for all; several: a battery's units)")
  parser.add_argument("--nworld", type=int, default=50, help="worlds per batch (default 50: a pickup batch)")
  parser.add_argument("--steps", type=int, default=50, help="steps in each timed graph")
  parser.add_argument("--rounds", type=int, default=5, help="host-loop rounds (graphs of steps / rounds steps)")
  parser.add_argument("--repeats", type=int, default=3, help="timings of each form, in rotated orders (median kept)")
  parser.add_argument("--warmup", type=int, default=20, help="steps before timing (fingers into contact)")
  parser.add_argument("--tolerance", type=float, default=1e-4, help="Warp solver tolerance")
  parser.add_argument("--iterations", type=int, default=100, help="Warp solver iteration cap")
  parser.add_argument("--unconditional", action="store_true", help="also with graph_conditional off")
  parser.add_argument("--loops", type=int, default=0, metavar="N",
                      help="also time the batches' pickup host loops for N chunks, in turn and interleaved (default 0: not)")
  parser.add_argument("--loop-chunk-steps", type=int, default=50, help="steps per chunk of --loops (default 50, the battery's)")
  parser.add_argument("--json", type=pathlib.Path, help="write the figures here")
  args = parser.parse_args()
  if args.loops < 0 or args.loop_chunk_steps <= 0 or args.loop_chunk_steps % warp_backend.CHECK_EVERY:
    _fail(f"--loops must be >= 0 and --loop-chunk-steps a positive multiple of {warp_backend.CHECK_EVERY}")
  if min(args.batches, args.nworld, args.steps, args.rounds, args.repeats) < 1 or args.rounds > args.steps:
    _fail("--batches, --nworld, --steps, --rounds and --repeats must be >= 1, --rounds at most --steps")
  if not all(young > 0 for young in args.moduli):
    _fail(f"--moduli must be > 0 Pa, got {args.moduli}")
  if not warp_backend.cuda_available():
    _fail("no CUDA device: this tool measures CUDA streams; run it on the GPU machine")
  rows = []
  with tempfile.TemporaryDirectory() as tmp, wp.ScopedDevice("cuda"):
    prepared = {
      young: warp_backend.prepare(bench.box_scene(bench.OBJECTS["box300"], pathlib.Path(tmp) / f"{young:g}", young=young), ProtocolConfig())
      for young in dict.fromkeys(args.moduli)
    }
    units = [prepared[args.moduli[k % len(args.moduli)]] for k in range(args.batches)]
    for conditional in [True, False] if args.unconditional else [True]:
      seconds, samples = measure(units, nworld=args.nworld, steps=args.steps, rounds=args.rounds, repeats=args.repeats,
                        warmup=args.warmup, tolerance=args.tolerance, iterations=args.iterations, conditional=conditional)
      loop = "conditional node" if conditional else f"fixed {args.iterations} iterations"
      moduli = ", ".join(f"{args.moduli[k % len(args.moduli)]:g}" for k in range(args.batches))
      print(f"box300, {args.batches} batches of {args.nworld} worlds (E {moduli} Pa), {args.steps} steps each, tolerance {args.tolerance:g},"
            f" cap {args.iterations}, solver loop as a {loop}:")
      reference = seconds["in turn"]
      for label, value in seconds.items():
        spread = samples.get(label)
        timings = f" (timings {', '.join(f'{v:.3f}' for v in spread)})" if spread and len(spread) > 1 else ""
        print(f"  {label:32s} {value:8.3f} s" if label.endswith(" alone")
              else f"  {label:32s} {value:8.3f} s   throughput {reference / value:5.2f} x the batches in turn{timings}")
      rows.append(dict(conditional=conditional, batches=args.batches, moduli=args.moduli, nworld=args.nworld, steps=args.steps,
                       tolerance=args.tolerance, iterations=args.iterations, seconds=seconds, samples=samples))
    if args.loops:
      seconds, samples = measure_loops(units, nworld=args.nworld, chunks=args.loops, chunk_steps=args.loop_chunk_steps,
                                       repeats=args.repeats, tolerance=args.tolerance, iterations=args.iterations)
      print(f"box300, the pickup host loops of {args.batches} batches of {args.nworld} worlds, {args.loops} chunks of"
            f" {args.loop_chunk_steps} steps from the grasps' start (batch set-up included), conditional solve loops:")
      for label, value in seconds.items():
        print(f"  {label:32s} {value:8.3f} s   throughput {seconds['loops in turn'] / value:5.2f} x the loops in turn"
              f" (timings {', '.join(f'{v:.3f}' for v in samples[label])})")
      rows.append(dict(loops=args.loops, loop_chunk_steps=args.loop_chunk_steps, batches=args.batches, nworld=args.nworld,
                       seconds=seconds, samples=samples))
  print(f"card: {wp.get_device('cuda').name}")
  if args.json:
    args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
  main()
