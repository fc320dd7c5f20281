"""Benchmark of the Warp backend against MuJoCo C: world-steps/s, battery wall time, GPU-hours.

Self-contained (no network, no mesher): the objects are structured tetrahedral boxes of the prism's
size (0.10 × 0.03 × 0.04 m) with ~300 and ~2,000 nodes, the hand attached, E = 2e5 Pa.

Measures, in one run:
  * MuJoCo C world-steps/s on this machine's CPU, one process and one process per core, each
    stepping a grasp in contact with the C backend's own controllers;
  * Warp world-steps/s at each --nworld (default 1, 64, 512, 2048, 8192) with the full per-step
    controller sequence of the batch, in CUDA graphs, and the peak GPU memory per world;
  * the wall time of the whole four-test battery for --grasps grasps of one (object, E) on the
    Warp backend (warp_dynamic.run_battery_batch: the pickup batch, the reorientation-fork batch,
    and each dynamic test's grasps × 16 directions as one batch), per batch, and from it
    DefGraspSim's study (34 objects × 50 grasps × 4 moduli × 4 tests) in GPU-hours;
  * whether 50 grasps × 16 directions of the ~2,000-node object fit in GPU memory;
  * with --concurrent K, the wall time of K such batteries at once (warp.run_concurrently: one
    CUDA stream each; the box at the paper's moduli in turn), and the study at that rate;
  * with --shared K, the box at K of the paper's soft moduli as one battery whose every batch holds
    all of their grasps (backends.warp_moduli), and the study at that rate; with --shared-objects
    N, N such shared batteries at once (several objects side by side, one CUDA stream each).

Usage: python tools/bench_warp.py [--json out.json] [--quick]
"""

from __future__ import annotations

import argparse
import collections
import json
import multiprocessing
import os
import pathlib
import platform
import sys
import tempfile
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

PRISM = (0.10, 0.03, 0.04)
OBJECTS = {"box300": (13, 4, 6), "box2000": (25, 8, 10)}  # nodes per axis: 312 and 2,000 nodes
TOP_DOWN = np.array([0.0, 0.70710678, 0.70710678, 0.0])  # approach −z, closing along world y
STUDY = dict(objects=34, grasps=50, moduli=4, tests=4)
DIRECTIONS = 16
GOAL_RATIO = 100.0
GOAL_GPU_HOURS = 1.0
# Fingers start this far outside the box's 3 cm sides, so timed steps are in contact [m].
START_GAP = 0.001


def _fail(message: str) -> None:
  print(f"bench_warp: {message}", file=sys.stderr)
  raise SystemExit(2)


try:
  import mujoco
  import warp as wp

  import mujoco_warp as mjw  # noqa: F401
except ImportError as missing:
  _fail(f"missing dependency ({missing}); install mujoco, mujoco-warp and warp-lang")

from mjdefgrasp.backends import mujoco_c  # noqa: E402
from mjdefgrasp.backends import warp as warp_backend  # noqa: E402
from mjdefgrasp.backends import warp_dynamic  # noqa: E402
from mjdefgrasp.backends import warp_efm  # noqa: E402
from mjdefgrasp.backends import warp_moduli  # noqa: E402
from mjdefgrasp.material import PAPER_MODULI, Material  # noqa: E402
from mjdefgrasp.mesh import io  # noqa: E402
from mjdefgrasp.mesh.source import load_object  # noqa: E402
from mjdefgrasp.protocol.config import ProtocolConfig  # noqa: E402
from mjdefgrasp.scene.build import SceneConfig, build_scene  # noqa: E402
from mjdefgrasp.tetra.tetmesh import structured_box  # noqa: E402

SOFT_MODULI = tuple(e for e in PAPER_MODULI if e < SceneConfig().newton_min_young)  # those a batch can share


def box_scene(counts: tuple[int, int, int], folder: pathlib.Path, young: float = 2e5, *, config: SceneConfig = SceneConfig()):
  mesh = structured_box(PRISM, counts)
  folder.mkdir(parents=True, exist_ok=True)
  path = folder / f"box_{mesh.num_nodes}.msh"
  io.save_tetmesh(mesh, path)
  return build_scene(load_object(path), Material(young=young), config=config)


def grasp_poses(n: int, rng: np.random.Generator) -> np.ndarray:
  """Top-down grasps across the 3 cm side at random positions along the box and heights [mesh frame]."""
  x = rng.uniform(-0.035, 0.035, n)
  z = rng.uniform(0.095, 0.106, n) - PRISM[2] / 2  # pads between the middle and the top of the box
  return np.column_stack([x, np.zeros(n), z, np.tile(TOP_DOWN, (n, 1))])


def in_contact_batch(wgm, poses: np.ndarray, sizes, *, warmup: int, **options):
  """A pickup batch of `poses` (warp._Batch with `options`) whose fingers start START_GAP outside
  the box's sides and are pressed on it by `warmup` steps, which also load every kernel (current
  Warp device, synchronized)."""
  batch = warp_backend._Batch(wgm, poses, sizes, **options)
  qpos = batch.d.qpos.numpy()
  qpos[:, wgm.grasp.hand.finger_qpos] = PRISM[1] / 2 + START_GAP
  batch.d.qpos.assign(qpos)
  mjw.forward(batch.m, batch.d)
  batch._sense()
  batch._chunk(warmup)
  wp.synchronize()
  return batch


def tolerance_arg(text: str) -> float | None:
  """A --tolerance value: 'scene' (None: the scene's) or a number."""
  return None if text == "scene" else float(text)


def tolerance_label(tolerance: float | None) -> str:
  return "scene" if tolerance is None else f"{tolerance:g}"


def iterations_arg(text: str) -> int | None:
  """An --iterations value: 'scene' (None: the scene's cap) or a count."""
  return None if text == "scene" else int(text)


# What the study projections leave out: every (object, E) is counted at the box's battery time,
# while at E >= SceneConfig.newton_min_young the scene's solver is Newton, many times slower per
# world-step on the GPU (README, Figures).
UNTIMED = (f"every unit counted at this box's time; at E >= {SceneConfig().newton_min_young:g} Pa the scene's solver"
           " is Newton, many times slower on the GPU")


def timestep_arg(text: str) -> float | None:
  """A --timestep value: 'scene' (None: the scene's, 1 ms) or a step [s] > 0."""
  if text == "scene":
    return None
  step = float(text)
  if not 0 < step < float("inf"):
    raise argparse.ArgumentTypeError(f"a timestep must be a finite step > 0 s, got {text}")
  return step


def solver_arg(text: str) -> str | None:
  """A --solver value: 'scene' (None: the scene's, CG) or a solver name."""
  return None if text == "scene" else warp_backend.SolverMethod(text).value


def setting_label(tolerance: float | None, iterations: int | None, solver: str | None = None) -> str:
  return tolerance_label(tolerance) + ("" if iterations is None else f", cap {iterations}") + ("" if solver is None else f", {solver}")


# -- MuJoCo C ---------------------------------------------------------------------------------
_C_MODEL: list = []  # the settled grasp model, handed to each worker once


def _c_init(gm) -> None:
  _C_MODEL[:] = [gm]


def _c_worker(args) -> tuple[int, float, int]:
  """Steps one grasp in contact for `seconds` of wall time; returns (steps, seconds, solver iterations)."""
  seconds, warmup = args
  gm = _C_MODEL[0]
  run = mujoco_c.GraspRun(gm, grasp_poses(1, np.random.default_rng(0))[0] + np.r_[gm.offset, np.zeros(4)])
  run.data.qpos[gm.hand.finger_qpos] = PRISM[1] / 2 + START_GAP
  mujoco.mj_forward(run.model, run.data)
  contacts = run.contacts()
  for _ in range(warmup):
    run.step(contacts)
    contacts = run.contacts()
  steps, iterations, started = 0, 0, time.perf_counter()
  while (elapsed := time.perf_counter() - started) < seconds:
    for _ in range(10):
      run.step(contacts)
      contacts = run.contacts()
      iterations += int(run.data.solver_niter[0])
    steps += 10
  return steps, elapsed, iterations


def bench_c(gm, *, seconds: float, warmup: int, processes: int) -> tuple[float, float]:
  """MuJoCo C steps/s of one grasp per process, summed over `processes` concurrent processes,
  and the mean solver iterations per step."""
  if processes == 1:
    _c_init(gm)
    outs = [_c_worker((seconds, warmup))]
  else:
    with multiprocessing.get_context("spawn").Pool(processes, initializer=_c_init, initargs=(gm,)) as pool:
      outs = pool.map(_c_worker, [(seconds, warmup)] * processes)
  # per-process rates summed: each process's own timed window, excluding its start-up
  return sum(d / s for d, s, _ in outs), sum(i for *_, i in outs) / sum(d for d, *_ in outs)


# -- Warp -------------------------------------------------------------------------------------
def bench_warp_steps(
  wgm, nworld: int, *, steps: int, warmup: int, device: str, tolerance: float | None = None, iterations: int | None = None,
  solver: str | None = None,
) -> dict:
  with wp.ScopedDevice(device):
    poses = grasp_poses(nworld, np.random.default_rng(nworld))
    sizes = warp_backend.buffer_sizes(wgm.model, settled_contacts=wgm.settled_contacts)
    for _ in range(warp_backend.MAX_RERUNS + 1):
      wp.synchronize()
      base = wp.get_mempool_used_mem_current(device) if device == "cuda" else 0
      batch = in_contact_batch(wgm, poses, sizes, warmup=warmup, tolerance=tolerance, iterations=iterations, solver=solver)
      stepped = warmup + steps  # every step the batch takes, for the share at the iteration cap
      overflow = int(np.bitwise_or.reduce(batch.d.overflow.numpy()))
      if overflow & warp_backend.BUFFER_OVERFLOWS:
        sizes = sizes.grown(overflow, current_nnz=batch.d.njmax_nnz)
        del batch
        continue
      if device == "cuda":
        with wp.ScopedCapture() as capture:
          batch._chunk(steps)
        if nworld < 512:  # one untimed launch; at large batches the launch overhead is noise
          wp.capture_launch(capture.graph)
          wp.synchronize()
          stepped += steps
        started = time.perf_counter()
        wp.capture_launch(capture.graph)
        wp.synchronize()
      else:
        started = time.perf_counter()
        batch._chunk(steps)
      seconds = time.perf_counter() - started
      overflow = int(np.bitwise_or.reduce(batch.d.overflow.numpy()))
      peak = (wp.get_mempool_used_mem_high(device) - base) if device == "cuda" else 0
      tally = batch.solver.summary()
      at_cap = tally["saturated_steps"]  # per world, steps whose solve stopped at the iteration cap
      return dict(
        nworld=nworld, tolerance=tolerance, iterations=iterations, solver=solver, world_steps_per_s=nworld * steps / seconds, steps=steps, seconds=seconds,
        buffer_overflow=bool(overflow & warp_backend.BUFFER_OVERFLOWS), iteration_cap_hit=bool(overflow & 512),
        mean_solver_iterations=tally["mean_solver_iterations"],
        batch_solver_iterations_per_step=tally["batch_solver_iterations"] / stepped,
        worlds_at_cap=int(np.count_nonzero(at_cap)), world_steps_at_cap_share=float(at_cap.sum()) / (nworld * stepped),
        peak_memory_per_world=peak / nworld, sizes=vars(sizes).copy(),
      )
  raise RuntimeError("buffers still overflow")


def status_counts(results) -> dict[str, int]:
  """How many grasps ended with each status, in order of first appearance."""
  return dict(collections.Counter(r.status.value for r in results))


def concurrent_batteries(counts, count: int, poses: np.ndarray, folder: pathlib.Path, *, tests: frozenset[str], tolerance,
                         iterations, solver, device: str, label: str, units: int, graph_conditional: bool | None = None,
                         chunk_steps: int = 50, config: SceneConfig = SceneConfig(), shared: bool = False,
                         objects: int = 1) -> dict:
  """`count` four-test batteries of `poses` at once, the box at the paper's moduli in turn (a
  repeated modulus is another unit to the card); their wall time and the study at that rate.
  graph_conditional, chunk_steps: as warp_dynamic.battery_steps takes them; config: the scene
  settings of the single battery they are compared with (its --timestep). shared: the `count`
  moduli (distinct, soft) as worlds of one battery instead (warp_moduli: every batch holds all
  of their grasps, each modulus's worlds scaled to it). objects (with shared): that many such
  shared batteries at once, one CUDA stream each, as several objects' would run (each its own
  copy of the box's models, so another object to the card)."""
  if objects > 1 and not shared:
    raise ValueError("objects > 1 needs shared")
  prepared, grasps = [], len(poses)
  for k in range(count * objects):
    scene = box_scene(counts, folder / f"unit{k}", young=PAPER_MODULI[k % count % len(PAPER_MODULI)], config=config)
    prepared.append(warp_backend.prepare(scene, ProtocolConfig()))
  if shared:
    prepared = [warp_moduli.Members.stacked(prepared[j * count:(j + 1) * count], [len(poses)] * count) for j in range(objects)]
    poses = np.tile(poses, (count, 1))
  started = time.perf_counter()
  ends = []

  def batch_ended(k: int, batch: str, report) -> None:
    ends.append(dict(unit=k, batch=batch, nworld=report.nworld, steps=report.steps, at_s=time.perf_counter() - started))
    reruns = getattr(report, "reruns", ())  # a batch re-run after a buffer overflow: the bits of each
    ends[-1]["reruns"] = list(reruns)
    print(f"    unit {k}: ended {batch:13s} {report.nworld:5d} worlds {report.steps:6d} steps"
          f" ({ends[-1]['at_s']:.1f} s into the run)"
          + (f", re-run {len(reruns)} times (overflow bits {', '.join(f'{b:#x}' for b in reruns)})" if reruns else ""),
          flush=True)

  loops = [
    warp_dynamic.battery_steps(
      unit, poses, ProtocolConfig(), tests=tests, device=device, iterations=iterations, tolerance=tolerance, solver=solver,
      on_batch=lambda batch, report, k=k: batch_ended(k, batch, report), graph_conditional=graph_conditional,
      chunk_steps=chunk_steps,
    )
    for k, unit in enumerate(prepared)
  ]
  values = warp_backend.run_concurrently(loops, device=device)
  wall = time.perf_counter() - started
  statuses = status_counts([r for results, _, _ in values for r in results])
  peak = int(wp.get_mempool_used_mem_high(device)) if device == "cuda" else 0
  batteries = count * objects
  hours = units * wall / batteries / 3600.0 if tests == warp_dynamic.TESTS else None
  loop_form = "solve loops as CUDA conditional nodes" if graph_conditional is None else f"graph_conditional {graph_conditional}"
  how = ("in one shared batch per phase" if objects == 1 else f"as {objects} objects' shared batteries at once") if shared else "at once"
  print(f"  {batteries} batteries ({', '.join(sorted(tests))}) of {grasps} grasps {how} ({loop_form}, chunks of {chunk_steps} steps),"
        f" Warp solver tolerance {label}: {wall:.1f} s wall,"
        f" {wall / batteries:.1f} s per battery ({statuses}); peak memory {peak / 2**30:.2f} GiB"
        + (f"; DefGraspSim study at this rate: {hours:.2f} GPU-hours (goal <= {GOAL_GPU_HOURS:g}; {UNTIMED})" if hours is not None else ""))
  return dict(batteries=batteries, shared=shared, objects=objects, grasps=grasps, tolerance=tolerance, iterations=iterations, solver=solver, wall_s=wall,
              graph_conditional=graph_conditional, chunk_steps=chunk_steps,
              statuses=statuses, peak_memory_bytes=peak, study_gpu_hours=hours, batches=ends)


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--json", type=pathlib.Path, help="write the figures here")
  parser.add_argument("--nworld", type=int, nargs="+", default=[1, 64, 512, 2048, 8192])
  parser.add_argument("--objects", nargs="+", default=list(OBJECTS), choices=list(OBJECTS))
  parser.add_argument("--steps", type=int, default=50, help="timed Warp steps (one CUDA graph)")
  parser.add_argument("--warmup", type=int, default=50, help="Warp steps before timing")
  parser.add_argument("--c-seconds", type=float, default=5.0, help="timed MuJoCo C wall time per process [s]")
  parser.add_argument("--c-warmup", type=int, default=20, help="MuJoCo C steps before timing")
  parser.add_argument("--grasps", type=int, default=50, help="grasps of the four-test battery run (0: none)")
  parser.add_argument("--battery-objects", nargs="+", default=list(OBJECTS), choices=list(OBJECTS),
                      help="objects whose battery is run (default: every benchmarked object)")
  parser.add_argument("--device", default="cuda", choices=["cuda", "cpu"])
  parser.add_argument("--iterations", type=iterations_arg, nargs="+", default=[None],
                      help="Warp solver iteration cap(s) of the step and battery runs, each with each tolerance;"
                           " 'scene' = the scene's (default). A batch iterates until its slowest world stops")
  parser.add_argument("--tolerance", type=tolerance_arg, nargs="+", default=[None],
                      help="Warp solver tolerance(s) of the step and battery runs; 'scene' = the scene's (default)")
  parser.add_argument("--solver", type=solver_arg, nargs="+", default=[None],
                      help="Warp constraint solver(s) (cg, newton) of the step and battery runs, each with each tolerance"
                           " and cap; 'scene' = the scene's (default, CG)")
  parser.add_argument("--timestep", type=timestep_arg, nargs="+", default=[None],
                      help="simulation step(s) [s] of the scene, each object run at each (MuJoCo C rows too);"
                           " the contacts kept as stiff (SceneConfig.with_timestep); 'scene' = 1 ms (default)")
  parser.add_argument("--young", type=float, nargs="+", default=[2e5],
                      help="Young's modulus [Pa] of the single battery, one battery each (default 2e5); with all of the"
                           " paper's moduli the study is projected from their own times")
  parser.add_argument("--concurrent", type=int, nargs="+", default=[], metavar="K",
                      help="also run K batteries at once, each K given (the box at the paper's moduli in turn)")
  parser.add_argument("--shared", type=int, nargs="+", default=[], metavar="K",
                      help="also run the box at K of the paper's soft moduli (2e4, 2e5, 2e6 Pa) as one battery, each K given:"
                           " every batch holds all K moduli's grasps, each modulus's worlds scaled to it (backends.warp_moduli)")
  parser.add_argument("--shared-objects", type=int, nargs="+", default=[1], metavar="N",
                      help="with --shared, each K as N objects' shared batteries at once, one CUDA stream each, each N given"
                           " (default 1: the one shared battery)")
  parser.add_argument("--battery-tests", nargs="+", default=sorted(warp_dynamic.TESTS), choices=sorted(warp_dynamic.TESTS),
                      help="tests of the battery runs (default all four; the study is projected only then)")
  parser.add_argument("--concurrent-unconditional", action="store_true",
                      help="with --concurrent, the concurrent batteries' solve loops as fixed loops of the iteration cap"
                           " (MuJoCo Warp's graph_conditional off; tools/bench_streams.py measures why)")
  parser.add_argument("--concurrent-chunk-steps", type=int, default=50,
                      help="with --concurrent, the concurrent batteries' steps between host checks (default 50, the battery's)")
  parser.add_argument("--no-single-battery", action="store_true",
                      help="with --concurrent, skip the single battery (its baseline measured by an earlier run on the same machine)")
  parser.add_argument("--mujoco-warp-solve", action="store_true",
                      help="MuJoCo Warp's own effective-metric product, M+K solve and CG preconditioner instead of backends.warp_efm's"
                           " (the backend's default): the baseline of what warp_efm saves")
  parser.add_argument("--efm-off", nargs="+", default=[], choices=list(warp_efm.FORMS), metavar="FORM",
                      help="backends.warp_efm default forms left out (MuJoCo Warp's own run there)")
  parser.add_argument("--quick", action="store_true", help="nworld 1 and 64, box300 only, no battery")
  args = parser.parse_args()
  if args.mujoco_warp_solve:
    warp_efm.restore()
  elif args.efm_off:
    warp_efm.install(**warp_efm.forms_without(args.efm_off))
  else:
    warp_efm.install_default()  # what put_warp_model would install: recorded below before any batch exists
  if args.device == "cuda" and not warp_backend.cuda_available():
    _fail("no CUDA device visible to Warp (use --device cpu for a functional check)")
  if args.quick:
    args.nworld, args.objects, args.grasps = [1, 64], ["box300"], 0
  battery_tests = frozenset(args.battery_tests)
  whole = battery_tests == warp_dynamic.TESTS  # the study is projected from whole batteries only
  if args.no_single_battery and not (args.concurrent or args.shared):
    _fail("--no-single-battery runs only the --concurrent or --shared batteries; give --concurrent K or --shared K")
  if any(n < 1 for n in args.shared_objects) or (args.shared_objects != [1] and not args.shared):
    _fail("--shared-objects N takes N >= 1, with --shared K")
  if any(not 2 <= k <= len(SOFT_MODULI) for k in args.shared):
    _fail(f"--shared K takes 2 to {len(SOFT_MODULI)} of the paper's soft moduli")
  for n in (args.steps, args.warmup, args.concurrent_chunk_steps):
    if n % warp_backend.CHECK_EVERY:
      _fail(f"--steps, --warmup and --concurrent-chunk-steps must be multiples of {warp_backend.CHECK_EVERY}")

  device_name = wp.get_device(args.device).name if args.device == "cuda" else platform.processor()
  out = dict(card=device_name, cpu=platform.processor() or platform.machine(), cores=os.cpu_count(),
             versions=dict(mujoco=mujoco.__version__, warp=wp.config.version), objects={},
             effective_metric="mujoco_warp" if args.mujoco_warp_solve else "warp_efm",
             warp_efm=warp_efm.installed())
  forms = "+".join(f for f, on in out["warp_efm"].items() if on) or "none: MuJoCo Warp's own"
  print(f"device: {device_name}; CPU cores: {os.cpu_count()}; effective-metric forms (backends.warp_efm): {forms}")
  folder = pathlib.Path(tempfile.mkdtemp())
  for name, timestep in [(n, t) for n in args.objects for t in args.timestep]:
    counts = OBJECTS[name]
    config = SceneConfig().with_timestep(timestep)
    scene = box_scene(counts, folder, config=config)
    nodes = scene.object.tet.num_nodes
    entry = dict(nodes=nodes, elements=scene.object.tet.num_elements, timestep=config.timestep)
    gm = mujoco_c.prepare(scene, ProtocolConfig())  # settled once, shared by both backends
    one, c_iterations = bench_c(gm, seconds=args.c_seconds, warmup=args.c_warmup, processes=1)
    cores, _ = bench_c(gm, seconds=args.c_seconds, warmup=args.c_warmup, processes=os.cpu_count() or 1)
    entry["c_steps_per_s_one_core"], entry["c_steps_per_s_all_cores"] = one, cores
    entry["c_mean_solver_iterations"] = c_iterations
    print(f"\n{name}, timestep {1e3 * entry['timestep']:g} ms: {nodes} nodes; MuJoCo C {one:.0f} steps/s on one core, {cores:.0f} on {os.cpu_count()};"
          f" solver iterations {c_iterations:.0f} per step")
    wgm = warp_backend.prepare(scene, ProtocolConfig(), grasp_model=gm)
    # The mempool's high-water mark cannot be reset, so a row's memory figure holds only while
    # each run is the largest so far: rows go in ascending nworld, and box2000's 50 x 16 fit check
    # takes its place among them (before the larger rows, so a run cut by a time limit has it).
    fit_nworld = STUDY["grasps"] * DIRECTIONS if name == "box2000" and args.device == "cuda" else None

    def fit_check(nworld: int) -> None:
      try:
        row = bench_warp_steps(wgm, nworld, steps=10, warmup=10, device=args.device)
        entry["fits_50x16"] = dict(fits=True, peak_memory_bytes=row["peak_memory_per_world"] * nworld)
        print(f"  {nworld} worlds (50 grasps x 16 directions): fit, {row['peak_memory_per_world'] * nworld / 2**30:.2f} GiB")
      except RuntimeError as error:
        entry["fits_50x16"] = dict(fits=False, error=str(error).splitlines()[0])
        print(f"  {nworld} worlds: did not fit ({error})")

    entry["warp"] = []
    settings = [(t, i, m) for t in args.tolerance for i in args.iterations for m in args.solver]
    for nworld, (tolerance, iterations, solver) in [(n, s) for n in sorted(args.nworld) for s in settings]:
      if fit_nworld is not None and nworld > fit_nworld:
        fit_check(fit_nworld)
        fit_nworld = None
      tol = setting_label(tolerance, iterations, solver)
      try:
        row = bench_warp_steps(wgm, nworld, steps=args.steps, warmup=args.warmup, device=args.device, tolerance=tolerance,
                               iterations=iterations, solver=solver)
      except RuntimeError as error:  # CUDA out of memory and the like: recorded, not hidden
        row = dict(nworld=nworld, tolerance=tolerance, iterations=iterations, solver=solver, error=str(error).splitlines()[0])
        print(f"  nworld {nworld:5d} tolerance {tol}: {row['error']}")
        entry["warp"].append(row)
        continue
      row["ratio_to_c_one_core"] = row["world_steps_per_s"] / one
      entry["warp"].append(row)
      print(
        f"  nworld {nworld:5d} tolerance {tol:>5s}: {row['world_steps_per_s']:9.0f} world-steps/s = {row['ratio_to_c_one_core']:6.1f}x one C core"
        f" (goal {GOAL_RATIO:g}x); {row['peak_memory_per_world'] / 2**20:7.2f} MiB/world;"
        f" solver iterations per world-step {row['mean_solver_iterations']:.0f}, per step of the batch (its slowest world)"
        f" {row['batch_solver_iterations_per_step']:.0f}; at the iteration cap: {row['worlds_at_cap']} worlds,"
        f" {100 * row['world_steps_at_cap_share']:.1f} % of world-steps"
        f"{'; BUFFER OVERFLOW' if row['buffer_overflow'] else ''}"
      )
    if fit_nworld is not None:
      fit_check(fit_nworld)
    unit_models = {scene.material.young: wgm}  # E [Pa] -> its prepared box, each settled once for every setting
    for tolerance, iterations, solver in settings if args.grasps and name in args.battery_objects else []:
      tol = setting_label(tolerance, iterations, solver)
      poses = grasp_poses(args.grasps, np.random.default_rng(7))
      units = STUDY["objects"] * STUDY["moduli"]
      measured = {}  # E [Pa] -> the single battery's wall time [s] at this setting
      for young in args.young if not args.no_single_battery else []:
        if young not in unit_models:
          unit_models[young] = warp_backend.prepare(
            box_scene(counts, folder / f"young{young:g}", young=young, config=config), ProtocolConfig())
        unit_wgm = unit_models[young]
        started = time.perf_counter()

        def batch_ended(batch: str, report, started=started) -> None:  # printed as it happens: a run cut by a time limit keeps them
          print(f"    ended {batch:13s} {report.nworld:5d} worlds {report.steps:6d} steps {report.wall_time:8.1f} s"
                f" ({time.perf_counter() - started:.1f} s into the battery); overflow re-runs {len(report.reruns)},"
                f" worlds at the iteration cap {np.count_nonzero(report.saturated_steps)}; solver iterations per world-step"
                f" {report.mean_solver_iterations:.0f}, per step of the batch {report.batch_solver_iterations / max(report.steps, 1):.0f}"
                f" (of its running worlds {report.running_batch_solver_iterations / max(report.steps, 1):.0f});"
                f" degenerate contacts kept out of the solve {int(report.degenerate_contacts.sum())}",
                flush=True)

        results, runs, reports = warp_dynamic.run_battery_batch(
          unit_wgm, poses, ProtocolConfig(), tests=battery_tests, device=args.device, iterations=iterations, tolerance=tolerance,
          solver=solver, on_batch=batch_ended,
        )
        battery = time.perf_counter() - started
        statuses = status_counts(results)
        phases = {
          key: dict(nworld=rep.nworld, wall_s=rep.wall_time, steps=rep.steps, reruns=len(rep.reruns),
                    saturated_worlds=int(np.count_nonzero(rep.saturated_steps)), peak_memory_bytes=rep.peak_memory,
                    mean_solver_iterations=rep.mean_solver_iterations,
                    batch_solver_iterations_per_step=rep.batch_solver_iterations / max(rep.steps, 1),
                    running_batch_solver_iterations_per_step=rep.running_batch_solver_iterations / max(rep.steps, 1),
                    degenerate_contacts=int(rep.degenerate_contacts.sum()))
          for key, rep in reports.items()
        }
        measured[young] = battery
        entry.setdefault("battery", []).append(dict(
          young=young, tolerance=tolerance, iterations=iterations, solver=solver, grasps=args.grasps, tests=sorted(battery_tests), wall_s=battery,
          statuses=statuses, phases=phases, study_gpu_hours=units * battery / 3600.0 if whole else None,
          peak_memory_bytes=max(p["peak_memory_bytes"] for p in phases.values()),
        ))
        kind = "four-test battery" if whole else f"battery ({', '.join(sorted(battery_tests))})"
        print(f"  {kind} of {args.grasps} grasps at E = {young:g} Pa, Warp solver tolerance {tol}, measured: {battery:.1f} s wall ({statuses})")
        for key, ph in phases.items():
          print(
            f"    {key:13s} {ph['nworld']:5d} worlds {ph['steps']:6d} steps {ph['wall_s']:8.1f} s"
            f"  re-runs {ph['reruns']}  worlds at the iteration cap {ph['saturated_worlds']}"
            f"  solver iterations per world-step {ph['mean_solver_iterations']:.0f}, per batch step {ph['batch_solver_iterations_per_step']:.0f}"
            f" (of its running worlds {ph['running_batch_solver_iterations_per_step']:.0f})"
          )
        if whole:
          print(
            f"  DefGraspSim study ({STUDY['objects']} objects x {STUDY['grasps']} grasps x {STUDY['moduli']} moduli x "
            f"{STUDY['tests']} tests) at this battery time: {units * battery / 3600.0:.2f} GPU-hours (goal <= {GOAL_GPU_HOURS:g};"
            f" {UNTIMED})"
          )
        # Small batches (50 pickup worlds over a 5 s hold) leave the card mostly idle; the same
        # world-steps at the best step rate measured above bound what fuller batches could reach.
        world_steps = sum(ph["nworld"] * ph["steps"] for ph in phases.values())
        rates = [r["world_steps_per_s"] for r in entry["warp"]
                 if (r.get("tolerance"), r.get("iterations"), r.get("solver")) == (tolerance, iterations, solver) and "world_steps_per_s" in r]
        entry["battery"][-1].update(world_steps=world_steps, world_steps_per_s=world_steps / battery)
        print(f"  battery world-steps: {world_steps:,} in {battery:.1f} s = {world_steps / battery:,.0f} world-steps/s", end="")
        if rates and whole:
          bound = units * world_steps / max(rates) / 3600.0
          entry["battery"][-1]["study_gpu_hours_at_best_rate"] = bound
          print(f"; at the best measured rate ({max(rates):,.0f} world-steps/s) the study would take {bound:.2f} GPU-hours", end="")
        print()
      if whole and all(e in measured for e in PAPER_MODULI):
        # each modulus at its own battery time, not every unit at the 2e5 Pa box's
        hours = STUDY["objects"] * sum(measured[e] for e in PAPER_MODULI) / 3600.0
        entry.setdefault("study_from_moduli", []).append(dict(
          tolerance=tolerance, iterations=iterations, solver=solver, battery_s={f"{e:g}": measured[e] for e in PAPER_MODULI},
          study_gpu_hours=hours))
        print(f"  DefGraspSim study with each of the paper's moduli at its own battery time here"
              f" ({', '.join(f'{e:g} Pa {measured[e]:.1f} s' for e in PAPER_MODULI)}): {hours:.2f} GPU-hours"
              f" (goal <= {GOAL_GPU_HOURS:g}; batteries one after another)")
      for count in args.concurrent:
        entry.setdefault("concurrent", []).append(
          concurrent_batteries(counts, count, poses, folder, tests=battery_tests, tolerance=tolerance, iterations=iterations,
                               solver=solver, device=args.device, label=tol, units=units,
                               graph_conditional=False if args.concurrent_unconditional else None,
                               chunk_steps=args.concurrent_chunk_steps, config=config)
        )
      for count in args.shared:
        for objects in args.shared_objects:
          entry.setdefault("shared", []).append(
            concurrent_batteries(counts, count, poses, folder, tests=battery_tests, tolerance=tolerance, iterations=iterations,
                                 solver=solver, device=args.device, label=tol, units=units, config=config, shared=True,
                                 objects=objects)
          )
    out["objects"][name if timestep is None else f"{name}@{timestep:g}s"] = entry
  if args.json:
    args.json.write_text(json.dumps(out, indent=2, default=float))
    print(f"\nwrote {args.json}")


if __name__ == "__main__":
  main()
