"""Would several (object, E) units in one world fill the card? The probe behind packing units.

A pickup batch is 50 worlds of one (object, E): too few to fill a GPU, and flex stiffness is per
model in MuJoCo Warp, so units of other moduli cannot join the batch as worlds. Side by side on
streams they gained nothing (tools/bench_streams.py, README). But stiffness is per flex, so one
model can hold K copies of the scene (platform, object, hand), each copy a unit with its own E,
a metre apart so they never touch: a world then steps K units with the same chain of kernel
launches as one. This tool measures what that gives before any backend is built on it.

For the 312-node box of tools/bench_warp.py with the hand, fingers pressed on it, it builds each
unit's in-contact pickup batch (bench_streams.in_contact_batch, --nworld grasps per copy), copies
their states into models of K = --copies copies (MjSpec.attach of each unit's scene), and times
CUDA graphs of --steps `mjw.step` calls (controls held: the step's cost, not the controllers') of

  * each unit's batch of --nworld worlds alone (K = 1), and the first K of them in turn;
  * the K-copy model with --nworld worlds (every world one grasp of each of the K units);
  * with a single modulus, one model of K × --nworld worlds (what a shared model would allow);

timed --repeats times in rotated orders, medians kept, and prints each form's throughput against
the units in turn, with the solve loop's iterations per step. Physics first: copies share each
world's constraint solve (its iterations, its convergence test over the whole world), so before
timing it steps the largest K-copy model and each unit alone --check-steps from the same states
and prints the largest node-position difference against the nodes' motion over those steps.

  python tools/bench_copies.py [--moduli 2e4 2e5 2e6 2e9] [--copies 1 2 4] [--nworld 50] [--steps 50] [--json PATH]
  python tools/bench_copies.py --device cpu --nworld 2 --copies 1 2 --steps 2 --check-steps 2   # a smoke run
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys
import tempfile
import time
import warnings

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tools")]

import bench_streams  # noqa: E402  (its in-contact batch, refused on a buffer overflow)
import bench_warp as bench  # noqa: E402  (the boxes and poses every GPU tool shares)
import mujoco  # noqa: E402
import warp as wp  # noqa: E402

import mujoco_warp as mjw  # noqa: E402
from mjdefgrasp.backends import warp as warp_backend  # noqa: E402
from mjdefgrasp.elasticity import warp_passive  # noqa: E402
from mjdefgrasp.protocol.config import ProtocolConfig  # noqa: E402
from mjdefgrasp.scene.build import FLEX_NAME  # noqa: E402

# Copies this far apart along x [m] never touch: the box is 0.10 m long, the platform 0.24 m.
SPACING = 1.0


def _fail(message: str) -> None:
  print(f"bench_copies: {message}", file=sys.stderr)
  sys.exit(2)


def copy_prefix(k: int) -> str:
  return "" if k == 0 else f"copy{k}/"


@dataclasses.dataclass(frozen=True, kw_only=True)
class Unit:
  """One (object, E): its scene and the Warp backend's model of it."""

  scene: object
  wgm: warp_backend.WarpGraspModel


@dataclasses.dataclass(frozen=True, kw_only=True)
class Copies:
  """A model of K units' scenes side by side; copy k's joints, dofs and actuators are the unit's,
  shifted by k times the unit's counts (checked when built)."""

  model: mujoco.MjModel
  units: list  # the Unit of each copy
  shifts: list  # x of each copy's place [m]


def build_copies(units: list, *, first_place: int = 0) -> Copies:
  """Copy k stands at x = (first_place + k) · SPACING. Copy 0's spec is the parent (its options,
  sizes and visual hold for all); copy k > 0 is attached with prefix copy{k}/."""
  parent = warp_backend.warp_spec(units[0].scene)
  for body in parent.worldbody.bodies:
    body.pos = body.pos + np.array([first_place * SPACING, 0.0, 0.0])
  with warnings.catch_warnings():
    # attach reports every option of the child it does not take; the parent's are the same
    warnings.simplefilter("ignore", UserWarning)
    for k, unit in enumerate(units[1:], start=1):
      frame = parent.worldbody.add_frame(pos=[(first_place + k) * SPACING, 0.0, 0.0])
      parent.attach(warp_backend.warp_spec(unit.scene), frame=frame, prefix=copy_prefix(k))
  model = parent.compile()
  one = units[0].wgm.model
  counts = {name: int(getattr(one, name)) for name in ("nq", "nv", "nu", "na", "neq")}
  for name, value in counts.items():
    if getattr(model, name) != len(units) * value:
      raise RuntimeError(f"{len(units)} copies have {getattr(model, name)} {name}, not {len(units)} × {value}")
  for j in range(one.njnt):
    name = mujoco.mj_id2name(one, mujoco.mjtObj.mjOBJ_JOINT, j)
    for k in range(len(units)) if name else ():
      jk = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, copy_prefix(k) + name)
      if model.jnt_qposadr[jk] != one.jnt_qposadr[j] + k * counts["nq"] or model.jnt_dofadr[jk] != one.jnt_dofadr[j] + k * counts["nv"]:
        raise RuntimeError(f"joint {copy_prefix(k) + name} is not at its unit's address shifted by copy {k}")
  shifts = [(first_place + k) * SPACING for k in range(len(units))]
  return Copies(model=model, units=list(units), shifts=shifts)


@dataclasses.dataclass(frozen=True, kw_only=True)
class States:
  """Per-world state rows of one unit's worlds (host arrays, shapes (n, count))."""

  rows: dict
  eq_active: np.ndarray
  time: np.ndarray

  @staticmethod
  def read(d) -> States:
    rows = {name: getattr(d, name).numpy().copy() for name in warp_backend.STATE_ROWS}
    return States(rows=rows, eq_active=d.eq_active.numpy().copy(), time=d.time.numpy().copy())

  def worlds(self, sel) -> States:
    return States(rows={k: v[sel] for k, v in self.rows.items()}, eq_active=self.eq_active[sel], time=self.time[sel])

  @staticmethod
  def joined(parts: list[States]) -> States:
    """The worlds of `parts` one after another, as one batch."""
    return States(rows={n: np.concatenate([s.rows[n] for s in parts]) for n in warp_backend.STATE_ROWS},
                  eq_active=np.concatenate([s.eq_active for s in parts]), time=np.concatenate([s.time for s in parts]))


class CopiesBatch:
  """MuJoCo Warp Model and Data of a Copies model; world w of copy k starts from `states[k]`'s world w."""

  def __init__(self, copies: Copies, states: list[States], *, tolerance: float, iterations: int):
    model, units = copies.model, copies.units
    nworld = len(states[0].time)
    self.m = warp_backend.put_warp_model(model)
    warp_backend.set_solver_options(self.m, iterations=iterations, tolerance=tolerance)
    for k, unit in enumerate(units):
      warp_passive.install_warp_passive(self.m, model, unit.wgm.grasp.material, flex_name=copy_prefix(k) + FLEX_NAME)
    warp_backend.install_contact_filter(self.m, nworld)
    one = warp_backend.buffer_sizes(units[0].wgm.model, settled_contacts=max(u.wgm.settled_contacts for u in units))
    k = len(units)
    sizes = warp_backend.BufferSizes(nconmax=k * one.nconmax, nccdmax=k * one.nccdmax, njmax=k * one.njmax)
    self.d = warp_backend.put_batch(model, mujoco.MjData(model), nworld, sizes)
    free = units[0].wgm.grasp.hand.free_qpos
    for name in warp_backend.STATE_ROWS:
      parts = [s.rows[name].copy() for s in states]
      if name == "qpos":
        for c, part in enumerate(parts):
          part[:, free] += copies.shifts[c]  # the hand's free joint is in world coordinates
      if getattr(self.d, name).shape[1]:
        getattr(self.d, name).assign(np.concatenate(parts, axis=1).astype(np.float32))
    if self.d.eq_active.shape[1]:
      self.d.eq_active.assign(np.concatenate([s.eq_active for s in states], axis=1))
    self.d.time.assign(states[0].time.astype(np.float32))
    flex = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_FLEX, copy_prefix(c) + FLEX_NAME) for c in range(k)]
    self.flex_verts = [(int(model.flex_vertadr[f]), int(model.flex_vertnum[f])) for f in flex]
    self.shifts = copies.shifts
    mjw.forward(self.m, self.d)

  def steps(self, n: int) -> None:
    for _ in range(n):
      mjw.step(self.m, self.d)

  def nodes(self) -> list[np.ndarray]:
    """Each copy's node positions in its own frame [m], shape (nworld, nvert, 3) per copy."""
    xpos = self.d.flexvert_xpos.numpy()
    return [xpos[:, a:a + n] - np.array([x, 0.0, 0.0]) for x, (a, n) in zip(self.shifts, self.flex_verts)]

  def buffer_overflow(self) -> int:
    """The buffer overflows (warp_backend.BUFFER_OVERFLOWS) any world had; the iteration cap is not one."""
    return int(np.bitwise_or.reduce(self.d.overflow.numpy())) & warp_backend.BUFFER_OVERFLOWS


def unit_states(units: list, nworld: int, *, warmup: int, tolerance: float, iterations: int) -> list[States]:
  """In-contact states of `nworld` grasps per unit: one pickup batch per distinct unit model, the
  j-th copy of a model taking its worlds j · nworld … (j + 1) · nworld (different grasps)."""
  by_model: dict[int, list[int]] = {}
  for k, unit in enumerate(units):
    by_model.setdefault(id(unit), []).append(k)
  out: list[States | None] = [None] * len(units)
  for seed, copies in enumerate(by_model.values()):
    batch = bench_streams.in_contact_batch(units[copies[0]].wgm, nworld * len(copies), seed=seed, warmup=warmup,
                                           tolerance=tolerance, iterations=iterations, conditional=True)
    states = States.read(batch.d)
    for j, k in enumerate(copies):
      out[k] = states.worlds(slice(j * nworld, (j + 1) * nworld))
  return out


def physics_check(units: list, states: list[States], *, steps: int, tolerance: float, iterations: int) -> dict:
  """Steps the K-copy model and each unit alone `steps` steps from the same states; per copy, the
  largest node-position difference [m] of the copy against its unit alone at the same place (what
  sharing a world's solve changes) and of the unit alone at place 0 against at the copy's place
  (what moving a float32 scene 1 m along x changes), and the largest node motion [m]."""
  together = CopiesBatch(build_copies(units), states, tolerance=tolerance, iterations=iterations)
  start = together.nodes()
  together.steps(steps)
  nodes = together.nodes()
  shared, moved = [], []
  for k, unit in enumerate(units):
    alone = {}
    for place in dict.fromkeys([k, 0]):
      batch = CopiesBatch(build_copies([unit], first_place=place), [states[k]], tolerance=tolerance, iterations=iterations)
      batch.steps(steps)
      alone[place] = batch.nodes()[0]
    shared.append(float(np.abs(alone[k] - nodes[k]).max()))
    moved.append(float(np.abs(alone[k] - alone[0]).max()))
  return dict(copies=len(units), steps=steps, shared_world=shared, translated=moved,
              max_motion=[float(np.abs(a - b).max()) for a, b in zip(nodes, start)],
              buffer_overflow=together.buffer_overflow())


def _graph(batch: CopiesBatch, steps: int):
  with wp.ScopedCapture() as capture:
    batch.steps(steps)
  return capture.graph


def _timed(batch: CopiesBatch, graph, steps: int) -> tuple[float, float]:
  """Wall time [s] of one launch of `graph` (on CPU: `steps` eager steps), and the solve loop's
  mean iterations per step over it (the slowest world's, which sets the loop's length)."""
  started = time.perf_counter()
  if graph is None:
    batch.steps(steps)
  else:
    wp.capture_launch(graph)
  wp.synchronize()
  seconds = time.perf_counter() - started
  return seconds, float(batch.d.solver_niter.numpy().max())


def measure(units: list, states: list[States], *, copies: list[int], steps: int, repeats: int, tolerance: float,
            iterations: int, shared: bool) -> dict:
  forms: dict[str, tuple[CopiesBatch, float]] = {}  # label -> (batch, units it steps)
  for k, (unit, s) in enumerate(zip(units, states)):
    forms[f"unit {k} alone"] = (CopiesBatch(build_copies([unit]), [s], tolerance=tolerance, iterations=iterations), 1)
  for k in copies:
    if k > 1:
      forms[f"{k} copies"] = (CopiesBatch(build_copies(units[:k]), states[:k], tolerance=tolerance, iterations=iterations), k)
      if shared:
        forms[f"one model, {k} x worlds"] = (CopiesBatch(build_copies(units[:1]), [States.joined(states[:k])],
                                                         tolerance=tolerance, iterations=iterations), k)
  cuda = wp.get_device().is_cuda
  graphs = {label: _graph(batch, steps) if cuda else None for label, (batch, _) in forms.items()}
  for label, (batch, _) in forms.items():  # every graph once before timing (loading, first-launch costs)
    _timed(batch, graphs[label], steps)
  labels = list(forms)
  samples: dict[str, list] = {label: [] for label in labels}
  iters: dict[str, list] = {label: [] for label in labels}
  for r in range(repeats):
    # a step's cost follows the state, which moves on with each timed run: rotated orders, medians
    for label in labels[r % len(labels):] + labels[: r % len(labels)]:
      seconds, niter = _timed(forms[label][0], graphs[label], steps)
      samples[label].append(seconds)
      iters[label].append(niter)
  overflow = {label: batch.buffer_overflow() for label, (batch, _) in forms.items()}
  return dict(seconds={label: float(np.median(v)) for label, v in samples.items()}, samples=samples,
              last_step_iterations=iters, units_stepped={label: n for label, (_, n) in forms.items()},
              buffer_overflow=overflow)


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--moduli", type=float, nargs="+", default=[2e5],
                      help="Young's moduli [Pa] of the copies, in turn (default 2e5 for all)")
  parser.add_argument("--copies", type=int, nargs="+", default=[1, 2, 4], help="copies per world to time (default 1 2 4)")
  parser.add_argument("--nworld", type=int, default=50, help="worlds per unit (default 50: a pickup batch)")
  parser.add_argument("--steps", type=int, default=50, help="steps in each timed graph")
  parser.add_argument("--repeats", type=int, default=3, help="timings of each form, in rotated orders (median kept)")
  parser.add_argument("--warmup", type=int, default=20, help="steps before timing (fingers into contact)")
  # Over 20 steps on the GPU two runs of a grasp in contact parted as far under a 1 m move alone as
  # under a shared world, so the check looks at the first steps.
  parser.add_argument("--check-steps", type=int, default=2, help="steps of the physics check (default 2; 0: none)")
  parser.add_argument("--tolerance", type=float, default=1e-4, help="Warp solver tolerance")
  parser.add_argument("--iterations", type=int, default=100, help="Warp solver iteration cap")
  parser.add_argument("--device", choices=["cuda", "cpu"], default="cuda")
  parser.add_argument("--json", type=pathlib.Path, help="write the figures here")
  args = parser.parse_args()
  if min(min(args.copies), args.nworld, args.steps, args.repeats, args.warmup) < 1 or args.check_steps < 0:
    _fail("--copies, --nworld, --steps, --repeats and --warmup must be >= 1, --check-steps >= 0")
  if not all(young > 0 for young in args.moduli):
    _fail(f"--moduli must be > 0 Pa, got {args.moduli}")
  if args.iterations < 1 or not args.tolerance > 0:
    _fail("--iterations must be >= 1 and --tolerance > 0")
  if args.device == "cuda" and not warp_backend.cuda_available():
    _fail("no CUDA device: run it on the GPU machine, or pass --device cpu for a smoke run")
  ncopies = max(args.copies)
  moduli = [args.moduli[k % len(args.moduli)] for k in range(ncopies)]
  options = dict(tolerance=args.tolerance, iterations=args.iterations)
  with tempfile.TemporaryDirectory() as tmp, wp.ScopedDevice(args.device):
    prepared = {}
    for young in dict.fromkeys(moduli):
      scene = bench.box_scene(bench.OBJECTS["box300"], pathlib.Path(tmp) / f"{young:g}", young=young)
      prepared[young] = Unit(scene=scene, wgm=warp_backend.prepare(scene, ProtocolConfig()))
    units = [prepared[young] for young in moduli]
    if len({warp_backend.solver_method(u.wgm.model) for u in units}) > 1:
      _fail(f"the moduli {moduli} run different constraint solvers (Newton from 1e8 Pa): one world runs one")
    states = unit_states(units, args.nworld, warmup=args.warmup, **options)
    figures = dict(moduli=moduli, nworld=args.nworld, steps=args.steps, device=wp.get_device().name, **options)
    if args.check_steps and ncopies > 1:
      check = physics_check(units, states, steps=args.check_steps, **options)
      figures["check"] = check
      um = lambda values: ", ".join(f"{v * 1e6:.3g}" for v in values)  # noqa: E731
      print(f"physics, {args.check_steps} steps from the same states, copies 0..{ncopies - 1}: the nodes moved up to"
            f" {um(check['max_motion'])} um; largest node-position difference of each copy against its unit alone at"
            f" the same place {um(check['shared_world'])} um; of the unit alone at x = 0 against at the copy's place"
            f" {um(check['translated'])} um" + (f" (BUFFER OVERFLOW {check['buffer_overflow']})" if check["buffer_overflow"] else ""))
    timing = measure(units, states, copies=args.copies, steps=args.steps, repeats=args.repeats,
                     shared=len(set(moduli)) == 1, **options)
    figures.update(timing)
    seconds = timing["seconds"]
    print(f"box300, {args.nworld} worlds per unit (E {', '.join(f'{y:g}' for y in moduli)} Pa), {args.steps} steps per"
          f" timing, tolerance {args.tolerance:g}, cap {args.iterations}, on {wp.get_device().name}:")
    for label, value in seconds.items():
      n = timing["units_stepped"][label]
      in_turn = sum(seconds[f"unit {k} alone"] for k in range(n))
      rate = args.nworld * n * args.steps / value
      gain = "" if label.endswith(" alone") else f"   throughput {in_turn / value:5.2f} x the {n} units in turn"
      print(f"  {label:24s} {value:8.3f} s  {1e3 * value / args.steps:7.2f} ms/step  {rate:9.0f} unit-world-steps/s"
            f"  loop {np.median(timing['last_step_iterations'][label]):5.0f} it{gain}"
            + (f"  BUFFER OVERFLOW {timing['buffer_overflow'][label]}" if timing["buffer_overflow"][label] else ""))
  if args.json:
    args.json.write_text(json.dumps(figures, indent=2, default=float))


if __name__ == "__main__":
  main()
