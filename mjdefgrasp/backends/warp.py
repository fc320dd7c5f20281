"""MuJoCo Warp backend: squeeze and pickup of many grasps of one (object, E) as worlds of one batch.

The static part is shared with the MuJoCo C backend: `mujoco_c.prepare` compiles the scene with
the hand and lets the object settle (one world, on the CPU, once per (object, E)); its settled
state seeds every world. The co-rotational plugin is stripped from the model MuJoCo Warp runs
and replaced by its Warp kernel (`elasticity.warp_passive`).

Per step, everything runs on the device with no host round trip: the squeeze law, the hand's
computed-torque control and the platform set point (`warp_kernels`), `mujoco_warp.step`, the
per-finger contact reduction and the per-world phase checks of `mujoco_c._simulate_pickup`. Steps
run in chunks, each after the first replayed as a graph (ChunkGraphs: a CUDA graph on CUDA, Warp's
recording of the launches on its CPU device); the host looks at the batch only between chunks
(all worlds finished? a buffer overflowed?) and at the end, where the metrics and features are
computed from node positions captured on the device at each world's phase boundaries.

Each host loop is a generator that yields once a chunk is launched, before it reads the batch
back (`pickup_batch_steps`); `drive` runs one to its end, and `run_concurrently` interleaves
several, each on its own CUDA stream, so the card steps their chunks side by side.

Every world runs until the last one finishes: a world that finished keeps being stepped (its
results were captured when it finished) — the cost of one batch.

A batch may hold the grasps of several moduli of one object (`warp_moduli.Members` in place of the
prepared model): it runs one modulus's model, the other moduli's worlds scaled to theirs by
dynamic similarity, each world seeded from, and reported as, its own unit.

Buffers (contacts, constraint rows, CCD) are sized from the model and the settled contact count
(`buffer_sizes`); any overflow MuJoCo Warp flags is detected at the next chunk boundary and the
whole batch is re-run with larger buffers (`BatchReport.reruns`), so contacts are never dropped
silently. Solver-iteration saturation is counted per world (`PickupResult.solver_warnings`: steps
at which the constraint solver stopped at `iterations`). A contact the float32 collider returns
without a finite point or unit normal is kept out of the constraint solve and counted per world
(`install_contact_filter`, `BatchReport.degenerate_contacts`).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import enum
import functools
import inspect
import math
import operator
import time as wallclock
from collections.abc import Callable, Generator, Sequence

import mujoco
import numpy as np
import warp as wp

import mujoco_warp as mjw
from mujoco_warp._src.types import ContactType, OverflowType

from mjdefgrasp.backends import mujoco_c
from mjdefgrasp.backends import warp_efm
from mjdefgrasp.backends import warp_init
from mjdefgrasp.backends import warp_kernels as kernels
from mjdefgrasp.backends import warp_moduli
from mjdefgrasp.dataset.schema import GraspStatus
from mjdefgrasp.elasticity import warp_passive
from mjdefgrasp.errors import InputError, SimulationError
from mjdefgrasp.hand import control
from mjdefgrasp.hand.attach import attach_hand
from mjdefgrasp.hand.control import hand_bodies
from mjdefgrasp.hand.geometry import FRANKA
from mjdefgrasp.material import ElasticModel, Material
from mjdefgrasp.metrics.deformation import max_deformation
from mjdefgrasp.metrics.features import grasp_features
from mjdefgrasp.metrics.stress import stress_summary
from mjdefgrasp.protocol import squeeze as squeeze_law
from mjdefgrasp.protocol.config import PickupSuccessRule, ProtocolConfig
from mjdefgrasp.scene.build import FLEX_NAME, Scene
from mjdefgrasp.scene.load import load_spec

PickupResult = mujoco_c.PickupResult

# The bit of a contact's type that gives it constraint rows: the contact filter clears it, and the
# kernels that read contacts skip a contact without it.
CONSTRAINT_BIT = int(ContactType.CONSTRAINT)
# Overflows a larger buffer cures (the batch is re-run); the others are reported.
BUFFER_OVERFLOWS = (
  OverflowType.NEFC | OverflowType.NJMAX_NNZ | OverflowType.BROADPHASE | OverflowType.NARROWPHASE | OverflowType.CCD
)
# The C backend checks divergence every this many steps; the chunk length must be a multiple.
CHECK_EVERY = 10
# Contacts per world as a multiple of the settled object's platform contacts: the platform and
# each pad can touch at most about one resting footprint's worth of the object's surface.
CONTACTS_PER_SETTLED_CONTACT = 3
MIN_CONTACTS = 64
# Each re-run after an overflow multiplies the overflowing buffers by this.
GROWTH = 2
MAX_RERUNS = 6
# The integration state a world is forked or resumed with (mj_getState INTEGRATION's arrays; time,
# eq_active and mocap are handled apart).
STATE_ROWS = ("qpos", "qvel", "act", "qacc_warmstart", "ctrl")
# Steps beyond the longest possible protocol before a world counts as stuck (a safety net).
EXTRA_STEPS = 100
# Floor of the convex collider's tolerance on the Warp model [m]. MuJoCo's default, 1e-6, is set
# for float64; in MuJoCo Warp's float32 EPA, an element edge lying flat on a box face ended on a
# degenerate face: the right depth but a NaN point and a zero normal, which turned the whole
# constraint solve NaN (prism grasp 3 on Warp's CPU device). `tools/warp_ccd_repro.py` finds that
# contact wrong up to 1.5e-6 and, from 2e-6, it and five perturbations of it agree with MuJoCo C's
# float64 ones. The floor is the smallest that works: the tolerance loosens every contact's
# depth, and at 1e-5 a grasp of the tests' 36-node box that C holds dropped on Warp.
WARP_CCD_TOLERANCE = 2e-6


class Device(str, enum.Enum):
  CUDA = "cuda"
  CPU = "cpu"


class SolverMethod(str, enum.Enum):
  """The Warp model's constraint solver (MuJoCo's opt.solver). Both minimize the same convex
  problem per step, so they differ in cost, not in the solution: CG takes hundreds of cheap
  iterations on this scene, Newton tens of factorizations of the ~1,000-DOF Hessian."""

  CG = "cg"
  NEWTON = "newton"

  @classmethod
  def parse(cls, name: SolverMethod | str, *, option: str = "--warp-solver") -> SolverMethod:
    try:
      return cls(name)
    except ValueError:
      raise InputError(f"{option} must be one of {[m.value for m in cls]}, got {name!r}") from None


_MJ_SOLVER = {SolverMethod.CG: mujoco.mjtSolver.mjSOL_CG, SolverMethod.NEWTON: mujoco.mjtSolver.mjSOL_NEWTON}


def with_solver(model: mujoco.MjModel, solver: SolverMethod | str | None) -> mujoco.MjModel:
  """`model`, or a copy whose constraint solver is `solver` (None: the scene's). A copy of the
  MjModel rather than a field of MuJoCo Warp's Model: put_model and put_data size the solver's
  buffers (Newton's Hessian and its Cholesky tiles) from it."""
  if solver is None:
    return model
  out = copy.copy(model)
  out.opt.solver = _MJ_SOLVER[SolverMethod.parse(solver)]
  return out


def hashed_settings() -> dict:
  """The backend's own settings that change its results, for the config hash of a warp run or
  study: a resumed run never mixes grasps simulated under other settings."""
  return {"ccd_tolerance": WARP_CCD_TOLERANCE, "contact_filter": "degenerate contacts out of the solve"}


def put_warp_model(model: mujoco.MjModel):
  """MuJoCo Warp's Model of `model` with the backend's float32 settings: overflows are read from
  d.overflow and handled, not printed, and the convex collider's tolerance is at least
  WARP_CCD_TOLERANCE (as put_model itself floors the constraint solver's tolerance). MuJoCo Warp's
  effective-metric product, M+K solve and CG preconditioner are warp_efm's (MuJoCo Warp's results
  up to float32 summation order, from fewer and cheaper kernels; warp_efm.install_default)."""
  warp_efm.install_default()
  m = mjw.put_model(model)
  warp_efm.prepare_model(m)
  m.opt.warn_overflow = 0
  m.opt.ccd_tolerance.fill_(max(float(model.opt.ccd_tolerance), WARP_CCD_TOLERANCE))
  return m


def set_solver_options(
  m, *, iterations: int | None, tolerance: float | None, graph_conditional: bool | None = None,
) -> None:
  """Sets the constraint and M+K solves' iteration cap, their tolerance and MuJoCo Warp's
  `opt.graph_conditional` on `m` (one batch's Model); None leaves each as the model has it."""
  if iterations is not None:
    if iterations < 1:
      raise InputError(f"solver iterations must be >= 1, got {iterations}")
    m.opt.iterations = int(iterations)
  if tolerance is not None:
    if not tolerance > 0:
      raise InputError(f"solver tolerance must be > 0, got {tolerance}")
    m.opt.tolerance.fill_(float(tolerance))
  if graph_conditional is not None:
    m.opt.graph_conditional = bool(graph_conditional)


def install_contact_filter(m, nworld: int) -> wp.array:
  """Installs MuJoCo Warp's contact-filter callback on `m` (one batch's Model); returns its count
  of degenerate contacts per world, shape (nworld,), int, added to at every step.

  Even above the WARP_CCD_TOLERANCE floor, float32 GJK/EPA now and then returns a box-against-
  tetrahedron contact with a finite distance but a NaN point and a zero normal (an element face
  or edge almost flat on the platform; seen on Warp's CPU device, the tests' 36-node box). One
  such contact turns every constraint force of its world non-finite, and the world fails where
  MuJoCo C holds the grasp. The callback runs after collision detection: such a contact gets no
  constraint rows that step (its neighbours on the element still push), and the count says how
  often a world needed it. Contacts are not otherwise touched.
  """
  degenerate = wp.zeros(nworld, dtype=int)
  previous = m.callback.contactfilter

  def contactfilter(m, d):
    if previous is not None:
      previous(m, d)
    wp.launch(
      kernels.degenerate_contacts_kernel, dim=d.naconmax,
      inputs=[d.nacon, d.naconmax, d.contact.dist, d.contact.pos, d.contact.frame, d.contact.worldid, CONSTRAINT_BIT],
      outputs=[d.contact.type, degenerate],
    )

  m.callback.contactfilter = contactfilter
  return degenerate


def solver_method(model: mujoco.MjModel) -> SolverMethod:
  """The constraint solver `model` runs on MuJoCo Warp (which has no PGS)."""
  for method, value in _MJ_SOLVER.items():
    if model.opt.solver == value:
      return method
  raise InputError(f"MuJoCo Warp runs the CG or Newton solver, the model sets {mujoco.mjtSolver(model.opt.solver).name}")


def cuda_available() -> bool:
  warp_init.init()  # the first call into Warp's runtime in every command
  return wp.is_cuda_available()


def require_deformable(material: Material) -> None:
  """Raises InputError for a rigid material: this backend simulates flex objects only."""
  if material.model is ElasticModel.RIGID:
    raise InputError("the warp backend runs deformable (flex) objects only; use --backend mujoco for a rigid object")


def resolve_device(device: str | Device) -> str:
  try:
    device = Device(device)
  except ValueError:
    raise InputError(f"unknown device {device!r}; choose cuda or cpu") from None
  if device is Device.CUDA and not cuda_available():
    raise InputError("--device cuda: Warp finds no CUDA device (no GPU or no driver); use --device cpu")
  return device.value


@dataclasses.dataclass(frozen=True, kw_only=True)
class BufferSizes:
  """MuJoCo Warp buffer sizes, per world.

  nconmax: contacts (pooled over the batch: nworld × nconmax in all).
  nccdmax: contacts from the CCD / flex narrow phase (≤ nconmax).
  njmax: constraint rows.
  njmax_nnz: non-zeros of the sparse constraint Jacobian; None: MuJoCo Warp's bound from the others.
  """

  nconmax: int
  nccdmax: int
  njmax: int
  njmax_nnz: int | None = None

  def at_least(self, other: BufferSizes | None) -> BufferSizes:
    """The larger of each size (a batch starting from what an earlier batch of the same model
    needed instead of overflowing into the same re-run)."""
    if other is None:
      return self
    nnz = None if self.njmax_nnz is None and other.njmax_nnz is None else max(self.njmax_nnz or 0, other.njmax_nnz or 0)
    return BufferSizes(nconmax=max(self.nconmax, other.nconmax), nccdmax=max(self.nccdmax, other.nccdmax),
                       njmax=max(self.njmax, other.njmax), njmax_nnz=nnz)

  def grown(self, overflow: int, *, current_nnz: int) -> BufferSizes:
    """Sizes after an overflow with bitmask `overflow` (OverflowType)."""
    nconmax, nccdmax, njmax, nnz = self.nconmax, self.nccdmax, self.njmax, self.njmax_nnz
    if overflow & (OverflowType.BROADPHASE | OverflowType.NARROWPHASE):
      nconmax *= GROWTH
      nccdmax *= GROWTH
      njmax *= GROWTH  # more contacts, more rows
    if overflow & OverflowType.CCD:
      nccdmax *= GROWTH
      nconmax = max(nconmax, nccdmax)
    if overflow & OverflowType.NEFC:
      njmax *= GROWTH
    if overflow & OverflowType.NJMAX_NNZ or (nnz is not None and njmax != self.njmax):
      nnz = GROWTH * max(current_nnz, nnz or 0)
    return BufferSizes(nconmax=nconmax, nccdmax=min(nccdmax, nconmax), njmax=njmax, njmax_nnz=nnz)


def buffer_sizes(model: mujoco.MjModel, *, settled_contacts: int) -> BufferSizes:
  """Sizes from the model and the settled object's contact count (verified at run time)."""
  nconmax = max(MIN_CONTACTS, CONTACTS_PER_SETTLED_CONTACT * settled_contacts)
  condim = int(max(model.geom_condim.max(initial=1), model.flex_condim.max(initial=1)))
  rows_per_contact = condim if model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC else max(1, 2 * (condim - 1))
  limited = int(np.sum(model.jnt_limited)) + int(np.sum(model.tendon_limited))
  equality_rows = sum(_EQUALITY_ROWS[int(t)] for t in model.eq_type)
  njmax = nconmax * rows_per_contact + limited + equality_rows
  return BufferSizes(nconmax=nconmax, nccdmax=nconmax, njmax=njmax)


_EQUALITY_ROWS = {
  int(mujoco.mjtEq.mjEQ_CONNECT): 3,
  int(mujoco.mjtEq.mjEQ_WELD): 6,
  int(mujoco.mjtEq.mjEQ_JOINT): 1,
  int(mujoco.mjtEq.mjEQ_TENDON): 1,
  int(mujoco.mjtEq.mjEQ_FLEX): 0,  # flex equalities add one row per edge; none in grasp scenes
}


@dataclasses.dataclass(frozen=True, kw_only=True)
class WarpGraspModel:
  """Static per-(object, material) data of the Warp backend.

  grasp: the C backend's GraspModel (ids, settled state, target force, reference mesh).
  model: the same scene compiled without C plugins, the model MuJoCo Warp runs.
  settled: MjData of `model` at the settled state (hand parked), the seed of every world.
  settled_contacts: contacts in the settled state (object on the platform).
  """

  grasp: mujoco_c.GraspModel
  model: mujoco.MjModel
  settled: mujoco.MjData
  settled_contacts: int


def warp_spec(scene: Scene) -> mujoco.MjSpec:
  """The scene as MuJoCo Warp runs it: the hand attached at its parked pose, the C plugin stripped
  (the co-rotational force comes from warp_passive's kernel instead)."""
  spec = load_spec(scene)
  attach_hand(spec, pose_world=mujoco_c._PARKED_POSE, prefix="hand/")
  warp_passive.strip_for_warp(spec)
  return spec


def prepare(scene: Scene, protocol: ProtocolConfig, *, grasp_model: mujoco_c.GraspModel | None = None) -> WarpGraspModel:
  """Settles the object on MuJoCo C (shared by all grasps) and compiles the Warp model.

  grasp_model: the scene's `mujoco_c.prepare` result, when the caller has it (skips the settle).
  """
  require_deformable(scene.material)
  gm = grasp_model if grasp_model is not None else mujoco_c.prepare(scene, protocol)
  model = warp_spec(scene).compile()
  if model.nq != gm.model.nq or model.nv != gm.model.nv or model.nu != gm.model.nu:
    raise SimulationError("stripping the C plugin changed the model's dimensions")
  c_data = mujoco.MjData(gm.model)
  mujoco.mj_setState(gm.model, c_data, gm.settled_state, mujoco_c._STATE)
  settled = mujoco.MjData(model)
  for name in STATE_ROWS:
    getattr(settled, name)[:] = getattr(c_data, name)
  settled.time = 0.0
  mujoco.mj_forward(model, settled)
  return WarpGraspModel(grasp=gm, model=model, settled=settled, settled_contacts=int(settled.ncon))


@dataclasses.dataclass(frozen=True, kw_only=True)
class BatchReport:
  """How a batch ran.

  nworld: worlds in the one batch; device: Warp device; sizes: buffer sizes of the final run;
  reruns: (overflow bitmask, sizes before) of each run abandoned for an overflow; steps: steps of
  the final run; wall_time: [s], all runs; saturated_steps: per world, steps at which the solver
  hit its iteration cap, shape (nworld,); solver_iterations: per world, solver iterations summed
  over its running steps, shape (nworld,); mean_solver_iterations: per running world-step;
  batch_solver_iterations: the largest world's iterations summed over steps (the batch's solve
  loop runs that long, see SolverTally); running_batch_solver_iterations: the same over the
  worlds still running at each step (finished worlds are stepped on: the gap between the two is
  what they cost the loop); other_overflows:
  bitmask of non-buffer overflows seen (iterations, line search); peak_memory: device memory
  high-water mark [bytes] (CUDA mempool; 0 on the CPU); solver: the constraint solver it ran;
  degenerate_contacts: per world, contacts kept out of the solve for a non-finite point or normal,
  summed over steps, shape (nworld,) (install_contact_filter).
  """

  nworld: int
  device: str
  sizes: BufferSizes
  reruns: tuple[tuple[int, BufferSizes], ...]
  steps: int
  wall_time: float
  saturated_steps: np.ndarray
  solver_iterations: np.ndarray
  mean_solver_iterations: float
  batch_solver_iterations: int
  running_batch_solver_iterations: int
  other_overflows: int
  peak_memory: int
  solver: SolverMethod
  degenerate_contacts: np.ndarray


@dataclasses.dataclass(frozen=True, kw_only=True)
class Squeezed:
  """The worlds' full state at F_p convergence (the reorientation test restarts from it).

  rows: integration state per name of STATE_ROWS, float64, shape (nworld, width); time: [s],
  shape (nworld,); filtered, integral: squeeze controller's filtered force and integral term [N],
  shape (nworld, 2); contact_separation: [m], shape (nworld,); contact_points: per world, the
  finger–object contact points then, world [m], shape (k, 3); NaN time where a world never
  converged. closing_axis: the hand's x axis then (world), shape (nworld, 3).
  """

  rows: dict[str, np.ndarray]
  time: np.ndarray
  closing_axis: np.ndarray
  filtered: np.ndarray
  integral: np.ndarray
  contact_separation: np.ndarray
  contact_points: list[np.ndarray]


@dataclasses.dataclass(frozen=True, kw_only=True)
class Resume:
  """Seeds a batch from captured states instead of fresh grasps: world i continues `squeezed`'s
  world `worlds[i]` with its squeeze target raised to `target_force[i]` [N] (raise_target: the
  ramp restarts at the resume time from the previous set point `previous_target[i]` / 2)."""

  squeezed: Squeezed
  worlds: np.ndarray
  target_force: np.ndarray
  previous_target: np.ndarray


@dataclasses.dataclass(frozen=True, kw_only=True)
class DeviceStates:
  """Fork states left on the device by a batch, for state forking without a host round trip.

  rows: per name of STATE_ROWS, (nworld, width) float32 arrays; time: (nworld,) [s]; device:
  the Warp device holding them. Row w is world w's fork (garbage where it took none).
  """

  rows: dict[str, wp.array]
  time: wp.array
  device: str


@dataclasses.dataclass(frozen=True, kw_only=True)
class BatchOutcome:
  """results, report; forks: per world, the state fork_delay after the platform's lowest point
  (mujoco_c.Fork, None where the grasp dropped or still touched the platform; None when no
  fork_delay was given); fork_states: the same forks on the device (row w: world w);
  squeezed: the states at F_p convergence (when asked for)."""

  results: list[PickupResult]
  report: BatchReport
  forks: list[mujoco_c.Fork | None] | None = None
  fork_states: DeviceStates | None = None
  squeezed: Squeezed | None = None


class ChunkGraphs:
  """Launches a batch's chunks of steps: the first uncaptured, each later one as a graph of its
  length, captured the first time that length comes (a direction batch's last chunk is shorter).
  A graph is a CUDA graph on CUDA and Warp's recording of the launches on its CPU device, which
  replays them without Python's per-launch cost.

  The first chunk loads every kernel, which a capture cannot. Uncaptured, MuJoCo Warp's solve
  loops (`wp.capture_while`) read their loop test back to the host at every iteration, so an
  uncaptured step costs more than a replayed one; where graphs are captured the first chunk is
  only CHECK_EVERY steps (`next_length`).

  run_steps: launches that many steps of the batch; capture: capture graphs, or run every chunk
  uncaptured.
  """

  def __init__(self, run_steps: Callable[[int], None], *, capture: bool):
    self.run_steps, self.capture = run_steps, capture
    self.graphs: dict[int, wp.Graph] = {}
    self.launched = False

  def next_length(self, *, chunk_steps: int, steps_left: int | None = None) -> int:
    """Steps of the next chunk: chunk_steps, CHECK_EVERY for a captured batch's first, never more
    than steps_left (None: no end)."""
    length = CHECK_EVERY if self.capture and not self.launched else chunk_steps
    return length if steps_left is None else min(length, steps_left)

  def launch(self, length: int) -> None:
    first, self.launched = not self.launched, True
    if not self.capture or first:
      self.run_steps(length)
      return
    if length not in self.graphs:
      with wp.ScopedCapture() as capture:
        self.run_steps(length)
      self.graphs[length] = capture.graph
    wp.capture_launch(self.graphs[length])


def drive(steps: Generator[None, None, object], *, device: str):
  """Runs a host loop (a generator of this module or warp_dynamic) to its end on `device`; returns
  its value."""
  return run_concurrently([steps], device=device)[0]


def driven(steps_function: Callable[..., Generator[None, None, object]]) -> Callable:
  """The function that runs the host loop `steps_function` makes to its end and returns its value
  (same arguments; device defaults to "cuda" in both)."""

  @functools.wraps(steps_function)
  def run(*args, device: str = "cuda", **kwargs):
    return drive(steps_function(*args, device=device, **kwargs), device=device)

  signature = inspect.signature(steps_function)
  returns = str(signature.return_annotation)  # "Generator[None, None, T]" (postponed annotations)
  prefix = "Generator[None, None, "
  if returns.startswith(prefix):
    run.__signature__ = signature.replace(return_annotation=returns[len(prefix) : -1])
  return run


def run_concurrently(
  loops: Sequence[Generator[None, None, object]], *, device: str,
  on_done: Callable[[int, object], None] | None = None,
) -> list:
  """Runs several host loops interleaved and returns their values, in order.

  Each loop in turn runs to its next yield (it has just launched a chunk) and hands on, so one
  loop's host checks and setup overlap the others' chunks on the device. On CUDA each loop has its
  own stream, entered around each of its turns (no stream scope spans a yield), so kernels of
  different loops may run side by side. A loop's per-chunk host checks read on its own stream
  (read_on_stream), so they wait for its chunk only; a read through `.numpy()` (the legacy
  default stream, which waits for every stream) would wait for the chunk the loop before it had
  just launched, and the chunks would run one after another. Reads through `.numpy()` remain
  where a batch is set up and read out, once per batch. On Warp's CPU device the loops simply
  alternate. on_done(k, value) is called as loop k ends, so a caller can
  save what finished; an exception in any loop ends them all. A batch report's wall time and
  peak memory then count the whole card's, shared with the other loops.
  """
  device = resolve_device(device)
  # a lone loop keeps the device's stream, as `drive` runs it (the path the GPU figures measured)
  streams = [wp.Stream(device) if device == "cuda" and len(loops) > 1 else None for _ in loops]
  values: list = [None] * len(loops)
  running = list(range(len(loops)))
  with wp.ScopedDevice(device):
    while running:
      for k in list(running):
        with wp.ScopedStream(streams[k]) if streams[k] is not None else contextlib.nullcontext():
          try:
            next(loops[k])
            continue
          except StopIteration as done:
            values[k] = done.value
        running.remove(k)
        if on_done is not None:
          on_done(k, values[k])
  return values


def read_on_stream(array: wp.array) -> np.ndarray:
  """`array`'s values on the host, copied on the current stream of its device once that stream's
  work is done: unlike `array.numpy()`, it does not wait for the device's other streams."""
  host = wp.empty(array.shape, dtype=array.dtype, device="cpu")
  wp.copy(host, array)  # on the source device's current stream (Warp's rule for device-to-host copies)
  if array.device.is_cuda:
    wp.synchronize_stream(array.device.stream)
  return host.numpy()


def run_pickup_batch(
  scene: Scene | WarpGraspModel,
  poses_mesh: np.ndarray,
  protocol: ProtocolConfig = ProtocolConfig(),
  *,
  device: str = "cuda",
) -> list[PickupResult]:
  """Squeeze + pickup of every pose (N, 7) [px py pz qw qx qy qz], mesh frame, as N worlds of one batch.

  The same PickupResult (statuses, metrics, features, arrays) as `mujoco_c.run_pickup` per pose.
  """
  return simulate_pickup_batch(scene, poses_mesh, protocol, device=device).results


def pickup_batch_steps(
  scene: Scene | WarpGraspModel | warp_moduli.Members,
  poses_mesh: np.ndarray,
  protocol: ProtocolConfig = ProtocolConfig(),
  *,
  device: str = "cuda",
  sizes: BufferSizes | None = None,
  chunk_steps: int = 200,
  capture_graph: bool = True,
  iterations: int | None = None,
  tolerance: float | None = None,
  solver: SolverMethod | str | None = None,
  fork_delay: float | None = None,
  capture_squeezed: bool = False,
  resume: Resume | None = None,
  hold_time: float | None = None,
  progress: str | None = None,
  graph_conditional: bool | None = None,
) -> Generator[None, None, BatchOutcome]:
  """Squeeze + pickup of every pose as worlds of one batch (run_pickup_batch), with its BatchReport;
  `sizes` overrides the derived buffer sizes.

  scene: one (object, E), or warp_moduli.Members: several moduli of one object, world w a grasp of
  unit `of_world[w]` (poses_mesh[w] its pose), the batch running the reference unit's model with
  the others' worlds scaled (warp_moduli); each world's result is its own unit's.

  chunk_steps: steps between host checks (a multiple of CHECK_EVERY); capture_graph: run every
  chunk after the first as a graph (ChunkGraphs: a CUDA graph, or Warp's recording of the
  launches on its CPU device; default True, on both; False: every step uncaptured).
  iterations: cap of the constraint solver and of the discrete integrator's M+K solve on the Warp
  model (None: the scene's). Without CUDA graph conditionals (Warp's CPU device) MuJoCo Warp runs
  the M+K solve for all `iterations`, converged or not, so CPU runs of small models want a cap
  near what the solves need. tolerance: the solvers' tolerance on the Warp model (None: the
  scene's; float32 rarely reaches 1e-6).
  solver: the Warp model's constraint solver, a SolverMethod (None: the scene's: CG below 1e8 Pa, Newton from there on).
  fork_delay: also fork each world this long [s] after the platform reached its lowest point
  (DynamicConfig.fork_delay), as mujoco_c.run_grasp's acceleration fork (BatchOutcome.forks).
  capture_squeezed: also return each world's state at F_p convergence (BatchOutcome.squeezed).
  resume: start from captured states instead (poses_mesh: each resumed world's grasp pose);
  hold_time: the pickup hold [s] (None: the protocol's). progress: show a bar of finished worlds
  with this description (None: no bar). graph_conditional: MuJoCo Warp's `opt.graph_conditional`
  on the batch's model (None: MuJoCo Warp's default, its solve loops as CUDA conditional nodes;
  False: fixed loops of the iteration caps, converged worlds idle in them). The form changes a
  step's cost, not its result (tests/test_warp_concurrent.py); tools/bench_streams.py and
  `bench_warp.py --concurrent-unconditional` time it against the default on the GPU.
  As a generator (a host loop for `run_concurrently`) it yields after launching each chunk;
  simulate_pickup_batch runs it to its end and returns the BatchOutcome.
  """
  poses = np.asarray(poses_mesh, dtype=np.float64)
  if poses.ndim != 2 or poses.shape[1] != 7 or len(poses) == 0 or not np.all(np.isfinite(poses)):
    raise InputError(f"grasp poses must be an (N, 7) array of finite numbers, got shape {poses.shape}")
  if chunk_steps <= 0 or chunk_steps % CHECK_EVERY:
    raise InputError(f"chunk_steps must be a positive multiple of {CHECK_EVERY}, got {chunk_steps}")
  device = resolve_device(device)
  members = as_members(scene, protocol, len(poses))
  wgm = members.reference_unit
  if any(u.grasp.protocol != protocol for u in members.units):
    raise InputError("the prepared model was settled under a different protocol")
  sizes = sizes or buffer_sizes(wgm.model, settled_contacts=max(u.settled_contacts for u in members.units))
  started = wallclock.perf_counter()
  reruns = []
  bar = progress_bar(progress, len(poses))
  for _ in range(MAX_RERUNS + 1):
    advance(bar, 0)
    # put_data refuses a seed beyond the buffers
    overflow = functools.reduce(operator.or_, (_seed_overflow(u.settled, sizes) for u in members.units))
    if not overflow:
      batch = _Batch(
        wgm, poses, sizes, iterations=iterations, tolerance=tolerance, solver=solver, fork_delay=fork_delay,
        capture_squeezed=capture_squeezed, resume=resume, hold_time=hold_time, graph_conditional=graph_conditional,
        members=members,
      )
      overflow = yield from batch.run(
        chunk_steps=chunk_steps, capture_graph=capture_graph, bar=bar,
      )
      if not overflow & BUFFER_OVERFLOWS:
        break
      nnz = batch.d.njmax_nnz
      del batch
    else:
      nnz = sizes.njmax_nnz or 0
    reruns.append((int(overflow), sizes))
    sizes = sizes.grown(int(overflow), current_nnz=nnz)
  else:
    raise SimulationError(f"MuJoCo Warp buffers still overflow (bits {overflow:#x}) after {MAX_RERUNS} re-runs")
  if bar is not None:
    bar.close()
  wall = wallclock.perf_counter() - started
  host = batch.host_arrays()
  results = [_result(members.unit(w), host, w, wall / len(poses)) for w in range(len(poses))]
  report = BatchReport(
    nworld=len(poses),
    device=device,
    sizes=sizes,
    reruns=tuple(reruns),
    steps=batch.steps,
    wall_time=wall,
    **host["solver"],
    degenerate_contacts=host["degenerate_contacts"],
    other_overflows=int(np.bitwise_or.reduce(host["overflow"]) & ~BUFFER_OVERFLOWS),
    peak_memory=int(wp.get_mempool_used_mem_high(device)) if device == "cuda" else 0,
  )
  forks = fork_states = None
  if fork_delay is not None:
    forks = [_fork(members.unit(w), host, w) for w in range(len(poses))]
    fork_states = DeviceStates(
      rows={name: batch.fork[name] for name in STATE_ROWS}, time=batch.fork["snap"]["time"], device=device,
    )
  squeezed = _squeezed(host, batch.max_points) if capture_squeezed else None
  return BatchOutcome(results=results, report=report, forks=forks, fork_states=fork_states, squeezed=squeezed)


simulate_pickup_batch = driven(pickup_batch_steps)


def as_members(scene: Scene | WarpGraspModel | warp_moduli.Members, protocol: ProtocolConfig, nworld: int) -> warp_moduli.Members:
  """The units of a batch of `nworld` worlds: `scene` itself when it is Members (checked to have
  one unit per world), else one unit, prepared from a Scene where needed."""
  if isinstance(scene, warp_moduli.Members):
    if scene.nworld != nworld:
      raise InputError(f"the batch's members name {scene.nworld} worlds for {nworld} poses")
    return scene
  wgm = scene if isinstance(scene, WarpGraspModel) else prepare(scene, protocol)
  return warp_moduli.Members.single(wgm, nworld)


def _squeezed(host: dict, capacity: int) -> Squeezed:
  counts = host["sqz_count"]
  if np.any(counts > capacity):
    raise SimulationError(f"a world had {counts.max()} finger contacts at F_p, more than the {capacity} captured")
  return Squeezed(
    rows={name: host[f"sqz_{name}"] for name in STATE_ROWS},
    time=host["force_time"],
    closing_axis=host["force_rotation"][:, :, 0],
    filtered=host["force_filtered"],
    integral=host["sqz_integral"],
    contact_separation=host["sq_contact_separation"].astype(np.float64),
    contact_points=[host["sqz_points"][w, : counts[w]] for w in range(len(counts))],
  )


def _fork(wgm: WarpGraspModel, host: dict, w: int) -> mujoco_c.Fork | None:
  """The captured fork of world w as the C backend's Fork (its state in the C model's layout)."""
  code = int(host["ev_status"][w])
  if not (host["fork_taken"][w] and host["fork_off"][w]) or code not in (kernels.STATUS_OK, kernels.STATUS_DROPPED_ON_PLATFORM):
    return None
  gm = wgm.grasp
  data = mujoco.MjData(gm.model)
  mujoco.mj_setState(gm.model, data, gm.settled_state, mujoco_c._STATE)
  for name in STATE_ROWS:
    getattr(data, name)[:] = host[f"fork_{name}"][w]
  data.time = float(host["fork_snap_time"][w])
  state = np.empty(mujoco.mj_stateSize(gm.model, mujoco_c._STATE))
  mujoco.mj_getState(gm.model, data, state, mujoco_c._STATE)
  rotation = host["fork_snap_rotation"][w]
  pads = host["fork_snap_pads"][w]
  tips = pads + (FRANKA.distal_edge_z - FRANKA.pad_centre_z) * rotation[:, 2][None]
  return mujoco_c.Fork(
    state=state,
    hand_pose=host["poses_world"][w].copy(),
    object_com=mujoco_c.centre_of_mass(gm, host["fork_snap_nodes"][w]),
    fingertip_midpoint=tips.mean(axis=0),
    finger_positions=host["fork_snap_finger_q"][w].copy(),
  )


def progress_bar(description: str | None, nworld: int):
  """A bar of finished worlds for one batch on stderr (None when description is None)."""
  if description is None:
    return None
  import sys

  from tqdm import tqdm

  return tqdm(total=nworld, desc=description, unit="world", file=sys.stderr, leave=False)


def advance(bar, finished: int) -> None:
  """Moves `bar` to `finished` worlds (a re-run after an overflow starts it again from 0)."""
  if bar is not None and finished != bar.n:
    bar.n = finished
    bar.refresh()


def _seed_overflow(seed: mujoco.MjData, sizes: BufferSizes) -> int:
  overflow = 0
  if seed.ncon > sizes.nconmax:
    overflow |= OverflowType.NARROWPHASE
  if seed.nefc > sizes.njmax:
    overflow |= OverflowType.NEFC
  return int(overflow)


def _params(protocol: ProtocolConfig, timestep: float) -> tuple[kernels.SqueezeParams, kernels.PickupParams]:
  sq, pk = protocol.squeeze, protocol.pickup
  s = kernels.SqueezeParams()
  s.timestep = timestep
  s.alpha = timestep / (sq.filter_time_constant + timestep)
  s.closing_speed = sq.closing_speed
  s.speed_gain = sq.speed_gain
  s.contact_force = sq.contact_force
  s.force_ramp_time = sq.force_ramp_time
  s.integral_gain = sq.integral_gain
  s.tolerance = sq.tolerance
  s.settle_window = sq.settle_window
  s.max_finger_force = sq.max_finger_force
  p = kernels.PickupParams()
  p.close_timeout = sq.close_timeout
  p.squeeze_timeout = sq.squeeze_timeout
  p.platform_speed = pk.platform_speed
  p.platform_drop = pk.platform_drop
  p.lowering_time = pk.lowering_time
  p.hold_time = pk.hold_time
  p.contact_loss_grace = pk.contact_loss_grace
  p.reference_rule = int(pk.success_rule is PickupSuccessRule.REFERENCE_STEPS)
  p.reference_steps = pk.reference_steps
  p.finger_closed = kernels.FINGER_CLOSED
  return s, p


def _max_steps(protocol: ProtocolConfig, timestep: float) -> int:
  sq, pk = protocol.squeeze, protocol.pickup
  longest = sq.close_timeout + sq.squeeze_timeout + pk.lowering_time + pk.hold_time
  return int(math.ceil(longest / timestep)) + EXTRA_STEPS


def put_batch(model: mujoco.MjModel, seed: mujoco.MjData, nworld: int, sizes: BufferSizes):
  """mujoco_warp Data of `nworld` copies of `seed` with the given buffer sizes (current device)."""
  return mjw.put_data(
    model, seed, nworld=nworld, nconmax=sizes.nconmax, nccdmax=sizes.nccdmax, njmax=sizes.njmax,
    njmax_nnz=sizes.njmax_nnz,
  )


def fork(model: mujoco.MjModel, seed: mujoco.MjData, d, sources: np.ndarray, sizes: BufferSizes):
  """State forking on the device: a new Data whose world i continues world `sources[i]` of `d`.

  Copies the integration state (time, qpos, qvel, act, warm start, ctrl, eq_active, mocap), so a
  grasp squeezed and lifted once seeds D direction worlds of a dynamic test.
  """
  sources = np.asarray(sources, dtype=np.int32)
  out = put_batch(model, seed, len(sources), sizes)
  rows = wp.array(sources, dtype=int)
  for name in STATE_ROWS:
    src, dst = getattr(d, name), getattr(out, name)
    if dst.shape[1]:
      wp.launch(kernels.gather_rows_float_kernel, dim=dst.shape, inputs=[src, rows], outputs=[dst])
  if out.eq_active.shape[1]:
    wp.launch(kernels.gather_rows_bool_kernel, dim=out.eq_active.shape, inputs=[d.eq_active, rows], outputs=[out.eq_active])
  wp.launch(kernels.gather_float_kernel, dim=len(sources), inputs=[d.time, rows], outputs=[out.time])
  if model.nmocap:
    out.mocap_pos.assign(d.mocap_pos.numpy()[sources])
    out.mocap_quat.assign(d.mocap_quat.numpy()[sources])
  return out


class HandDrive:
  """The hand on the device, shared by the pickup and direction batches: its task-space
  controller (hand_control_kernel, the C backend's control.apply_hand_control) and the per-finger
  contact reduction (finger_contacts_kernel, the C backend's sensing.finger_contacts).

  target: the controller's per-world set points (pos, quat, linvel, angvel, linacc, angacc),
  written by the batch; contacts: per world and finger, closing-axis force [N], count, point sum
  [m], deepest contact depth [m], and whether the object touches the platform, rewritten by sense().
  force_scale: 1 / s per world of a batch of several moduli (warp_moduli.Members.force_scale):
  the sensed forces are given in the unscaled world's newtons (None: a batch of one modulus).
  """

  def __init__(
    self, model: mujoco.MjModel, gm: mujoco_c.GraspModel, nworld: int, pose_world: np.ndarray | None = None, *,
    force_scale: wp.array | None = None,
  ):
    ids = self.ids = gm.hand
    self.force_scale = force_scale
    self.nworld, self.flex_id, self.platform_geom = nworld, gm.flex_id, gm.platform_geom
    gains = control.HandGains.for_timestep(float(model.opt.timestep))
    self.gains = (
      gains.linear_frequency**2, 2.0 * gains.damping_ratio * gains.linear_frequency,
      gains.angular_frequency**2, 2.0 * gains.damping_ratio * gains.angular_frequency,
    )
    bodies = hand_bodies(ids)
    self.bodies = wp.array(bodies.astype(np.int32), dtype=int)
    self.body_mass = wp.array(model.body_mass[bodies].astype(np.float32), dtype=float)
    self.body_inertia = wp.array(model.body_inertia[bodies].astype(np.float32), dtype=wp.vec3)
    self.hand_actuators = wp.array(ids.hand_actuators.astype(np.int32), dtype=int)
    self.finger_geoms = wp.array(ids.finger_geoms.astype(np.int32), dtype=int)
    vec = lambda a: wp.array(np.asarray(a, dtype=np.float32), dtype=wp.vec3)  # noqa: E731
    zeros = np.zeros((nworld, 3))
    pose = np.zeros((nworld, 7)) if pose_world is None else pose_world
    self.target = dict(
      pos=vec(pose[:, :3]), quat=wp.array(pose[:, 3:].astype(np.float32), dtype=wp.vec4), linvel=vec(zeros),
      angvel=vec(zeros), linacc=vec(zeros), angacc=vec(zeros),
    )
    self.contacts = dict(
      force=wp.zeros((nworld, 2), dtype=float), count=wp.zeros((nworld, 2), dtype=int),
      point_sum=wp.zeros((nworld, 2), dtype=wp.vec3), depth=wp.zeros((nworld, 2), dtype=float),
      on_platform=wp.zeros(nworld, dtype=int),
    )

  def control(self, d) -> None:
    """Hand motor controls into d.ctrl from the target (kinematics of d must be current)."""
    t = self.target
    kp_lin, kd_lin, kp_ang, kd_ang = self.gains
    wp.launch(
      kernels.hand_control_kernel,
      dim=self.nworld,
      inputs=[
        d.qpos, d.qvel, d.xipos, d.ximat, self.ids.free_qpos, self.ids.free_dof, self.bodies, self.body_mass,
        self.body_inertia, kp_lin, kd_lin, kp_ang, kd_ang, t["pos"], t["quat"], t["linvel"], t["angvel"],
        t["linacc"], t["angacc"], self.hand_actuators,
      ],
      outputs=[d.ctrl],
    )

  def sense(self, m, d) -> None:
    """Rewrites `contacts` from d's contacts and constraint forces."""
    c = self.contacts
    wp.launch(
      kernels.clear_contacts_kernel, dim=self.nworld,
      inputs=[c["force"], c["count"], c["point_sum"], c["depth"], c["on_platform"]],
    )
    wp.launch(
      kernels.finger_contacts_kernel,
      dim=d.naconmax,
      inputs=[
        m.opt.cone, d.nacon, d.naconmax, d.contact.geom, d.contact.flex, d.contact.pos, d.contact.dist, d.contact.frame,
        d.contact.friction, d.contact.dim, d.contact.efc_address, d.contact.adhesion, d.contact.worldid,
        d.contact.type, CONSTRAINT_BIT, d.efc.force, d.njmax, d.xmat, self.ids.hand_body, self.finger_geoms,
        self.flex_id, self.platform_geom,
      ],
      outputs=[c["force"], c["count"], c["point_sum"], c["depth"], c["on_platform"]],
    )
    warp_moduli.unscale_forces(c["force"], self.force_scale)


class SolverTally:
  """The constraint solver's work per step, counted on the device (no host sync).

  saturated: per world, running steps whose solve stopped at the iteration cap, shape (nworld,);
  iterations_run: per world, solver iterations summed over its running steps, shape (nworld,);
  running_steps: per world, steps it ran, shape (nworld,); batch_iterations: shape (1,), the
  largest world's iterations summed over steps. MuJoCo Warp's solve loops until no world is still
  iterating, so this, not the mean, is what the batch paid. method: the solver counted.
  """

  def __init__(self, nworld: int, iterations: int, method: SolverMethod):
    self.nworld, self.iterations, self.method = nworld, iterations, method
    self.saturated = wp.zeros(nworld, dtype=int)
    self.iterations_run = wp.zeros(nworld, dtype=int)
    self.running_steps = wp.zeros(nworld, dtype=int)
    self.batch_iterations = wp.zeros(2, dtype=int)  # all worlds, running worlds
    self._step_max = wp.zeros(2, dtype=int)

  def record(self, d, phase, finished: int) -> None:
    """After a step; a world counts as running while phase[w] != finished."""
    wp.launch(
      kernels.solver_tally_kernel, dim=self.nworld, inputs=[phase, finished, d.solver_niter, self.iterations],
      outputs=[self.saturated, self.iterations_run, self.running_steps, self._step_max],
    )
    wp.launch(kernels.batch_tally_kernel, dim=1, inputs=[self._step_max], outputs=[self.batch_iterations])

  def summary(self) -> dict:
    """The batch reports' fields (host sync): saturated_steps and solver_iterations per world,
    mean_solver_iterations per running world-step, batch_solver_iterations,
    running_batch_solver_iterations, solver."""
    iterations_run = self.iterations_run.numpy()
    batch_iterations = self.batch_iterations.numpy()
    return dict(
      saturated_steps=self.saturated.numpy(), solver_iterations=iterations_run,
      mean_solver_iterations=float(iterations_run.sum()) / max(int(self.running_steps.numpy().sum()), 1),
      batch_solver_iterations=int(batch_iterations[0]), running_batch_solver_iterations=int(batch_iterations[1]),
      solver=self.method,
    )


class _Batch:
  """One attempt: device buffers, the step sequence and the chunked loop (current Warp device)."""

  def __init__(
    self, wgm: WarpGraspModel, poses_mesh: np.ndarray, sizes: BufferSizes, *, iterations: int | None = None,
    tolerance: float | None = None, solver: SolverMethod | str | None = None, fork_delay: float | None = None,
    capture_squeezed: bool = False, resume: Resume | None = None, hold_time: float | None = None,
    graph_conditional: bool | None = None, members: warp_moduli.Members | None = None,
  ):
    gm, model = wgm.grasp, with_solver(wgm.model, solver)
    ids = gm.hand
    self.wgm, self.sizes = wgm, sizes
    n = self.nworld = len(poses_mesh)
    self.members = members = members or warp_moduli.Members.single(wgm, n)
    if members.nworld != n or members.reference_unit is not wgm:
      raise InputError("a batch's members must name one unit per world and run the reference unit's model")
    self.m = put_warp_model(model)
    set_solver_options(self.m, iterations=iterations, tolerance=tolerance, graph_conditional=graph_conditional)
    members.install(self.m, model)
    warp_passive.install_warp_passive(self.m, model, gm.material, flex_name=FLEX_NAME)
    self.degenerate_contacts = install_contact_filter(self.m, n)
    self.d = put_batch(model, wgm.settled, n, sizes)
    poses_world = poses_mesh.copy()
    poses_world[:, :3] += gm.offset
    self.poses_world = poses_world
    # each world starts from its own unit's settled object (its modulus sags it differently)
    seeds = {name: np.stack([getattr(u.settled, name) for u in members.units])[members.of_world] for name in STATE_ROWS}
    qpos, qvel = seeds["qpos"], seeds["qvel"]
    qpos[:, ids.free_qpos : ids.free_qpos + 7] = poses_world
    qvel[:, ids.free_dof : ids.free_dof + 6] = 0.0
    qpos[:, ids.finger_qpos] = FRANKA.max_travel  # fully open
    qvel[:, ids.finger_dofs] = 0.0
    self.resume = resume
    if resume is None:
      for name, rows in seeds.items():
        if getattr(self.d, name).shape[1]:
          getattr(self.d, name).assign(rows.astype(np.float32))
    else:
      for name in STATE_ROWS:
        if getattr(self.d, name).shape[1]:
          getattr(self.d, name).assign(resume.squeezed.rows[name][resume.worlds].astype(np.float32))
      self.d.time.assign(resume.squeezed.time[resume.worlds].astype(np.float32))

    flex = gm.flex_id
    self.vert_start = int(model.flex_vertadr[flex])
    self.nvert = int(model.flex_vertnum[flex])
    self.squeeze_params, self.pickup_params = _params(gm.protocol, float(model.opt.timestep))
    if hold_time is not None:
      self.pickup_params.hold_time = float(hold_time)
    self.max_steps = _max_steps(gm.protocol, float(model.opt.timestep))
    self.ids = ids
    self.hand = HandDrive(model, gm, n, poses_world, force_scale=members.force_scale())
    self.target, self.contacts, self.finger_geoms = self.hand.target, self.hand.contacts, self.hand.finger_geoms
    self.finger_qpos = wp.vec2i(*map(int, ids.finger_qpos))
    self.finger_dof = wp.vec2i(*map(int, ids.finger_dofs))
    self.finger_actuator = wp.vec2i(*map(int, ids.finger_actuators))
    self.pad_sites = wp.vec2i(*map(int, ids.pad_sites))

    zero = np.zeros(n, dtype=np.float32)
    unit_force = np.array([u.grasp.target_force for u in members.units])[members.of_world]
    self.target_force = wp.array(unit_force.astype(np.float32), dtype=float)
    nan = np.full(n, np.nan, dtype=np.float32)
    ints = lambda: wp.zeros(n, dtype=int)  # noqa: E731
    floats2 = lambda: wp.zeros((n, 2), dtype=float)  # noqa: E731
    self.sq = dict(
      phase=ints(), contact_time=wp.array(nan), contact_separation=wp.array(nan), filtered=floats2(),
      integral=floats2(), within_since=wp.array(nan), converged_time=wp.array(nan), ramp_from=wp.array(zero),
    )
    if resume is not None:
      # squeeze.raise_target, per world
      sel, f32 = resume.worlds, lambda a: np.asarray(a, dtype=np.float32)  # noqa: E731
      self.target_force.assign(f32(resume.target_force))
      self.sq["phase"].assign(np.full(n, kernels.SQUEEZE_SQUEEZING, dtype=np.int32))
      self.sq["contact_time"].assign(f32(resume.squeezed.time[sel]))
      self.sq["contact_separation"].assign(f32(resume.squeezed.contact_separation[sel]))
      self.sq["filtered"].assign(f32(resume.squeezed.filtered[sel]))
      self.sq["integral"].assign(f32(resume.squeezed.integral[sel]))
      self.sq["ramp_from"].assign(f32(0.5 * np.asarray(resume.previous_target)))
    self.div = dict(nonfinite=ints(), speed=wp.array(zero), spread=wp.array(zero))
    self.ev = dict(
      world_phase=ints(), status=ints(), diverged=ints(), pickup_start=wp.array(nan),
      lost_since=wp.array(np.full((n, 2), np.nan, dtype=np.float32), dtype=float), steps_off=ints(),
      lift_captured=ints(), end_time=wp.array(nan), lifted=ints(), held=ints(),
      capture_force=ints(), capture_lift=ints(), capture_end=ints(),
    )
    self.solver = SolverTally(n, int(self.m.opt.iterations), solver_method(model))
    self.snap = {key: self._snapshot() for key in ("force", "lift", "end")}
    self.fork_offset = None if fork_delay is None else gm.protocol.pickup.lowering_time + float(fork_delay)
    if self.fork_offset is not None:
      rows = lambda name: wp.zeros(getattr(self.d, name).shape, dtype=float)  # noqa: E731
      self.fork = dict(flag=ints(), taken=ints(), off=ints(), snap=self._snapshot())
      self.fork.update({name: rows(name) for name in STATE_ROWS})
    self.squeezed = None
    # a world's finger contacts at F_p: at most its share of the contact pool, doubled for slack
    self.max_points = 2 * sizes.nconmax
    if capture_squeezed:
      rows = lambda name: wp.zeros(getattr(self.d, name).shape, dtype=float)  # noqa: E731
      self.squeezed = {name: rows(name) for name in STATE_ROWS}
      self.squeezed.update(
        integral=floats2(), count=ints(), points=wp.zeros((n, self.max_points), dtype=wp.vec3),
      )
    self.steps = 0

  def _snapshot(self) -> dict:
    n = self.nworld
    return dict(
      time=wp.array(np.full(n, np.nan, dtype=np.float32)), finger_q=wp.zeros((n, 2), dtype=float),
      surface_separation=wp.zeros(n, dtype=float),
      rotation=wp.zeros(n, dtype=wp.mat33), pads=wp.zeros((n, 2), dtype=wp.vec3),
      count=wp.zeros((n, 2), dtype=int), point_sum=wp.zeros((n, 2), dtype=wp.vec3),
      filtered=wp.zeros((n, 2), dtype=float), nodes=wp.zeros((n, self.nvert), dtype=wp.vec3),
    )

  # -- device steps ---------------------------------------------------------------------------
  def _sense(self) -> None:
    self.hand.sense(self.m, self.d)

  def _control(self) -> None:
    m, d, sq, c = self.m, self.d, self.sq, self.contacts
    mjw.kinematics(m, d)  # the hand controller reads the bodies at the current qpos, as in C
    wp.launch(
      kernels.squeeze_kernel,
      dim=self.nworld,
      inputs=[
        self.squeeze_params, d.time, d.qpos, d.qvel, self.finger_qpos, self.finger_dof, c["force"], c["count"],
        c["depth"], self.target_force, sq["ramp_from"], self.finger_actuator, sq["phase"], sq["contact_time"], sq["contact_separation"],
        sq["filtered"], sq["integral"], sq["within_since"], sq["converged_time"],
      ],
      outputs=[d.ctrl],
    )
    self.hand.control(d)
    wp.launch(
      kernels.platform_kernel,
      dim=self.nworld,
      inputs=[self.pickup_params, d.time, self.ev["world_phase"], self.ev["pickup_start"], self.wgm.grasp.platform_actuator],
      outputs=[d.ctrl],
    )

  def _events(self, check: bool) -> None:
    d, ev, dv, c = self.d, self.ev, self.div, self.contacts
    limits = self.wgm.grasp.protocol.divergence
    if check:
      wp.launch(kernels.clear_divergence_kernel, dim=self.nworld, inputs=[dv["nonfinite"], dv["speed"], dv["spread"]])
      width = max(d.qpos.shape[1], d.qvel.shape[1], d.flexvert_xpos.shape[1])
      wp.launch(
        kernels.divergence_kernel,
        dim=(self.nworld, width),
        inputs=[d.qpos, d.qvel, d.flexvert_xpos, self.target["pos"], 1],
        outputs=[dv["nonfinite"], dv["speed"], dv["spread"]],
      )
    if self.fork_offset is not None:
      self._capture_fork()
    wp.launch(
      kernels.pickup_events_kernel,
      dim=self.nworld,
      inputs=[
        self.pickup_params, d.time, d.qpos, self.finger_qpos, c["count"], c["on_platform"], self.sq["phase"],
        self.sq["contact_time"], int(check), dv["nonfinite"], dv["speed"], dv["spread"],
        float(limits.max_node_speed), float(limits.max_node_distance),
        ev["world_phase"], ev["status"], ev["diverged"], ev["pickup_start"], ev["lost_since"], ev["steps_off"],
        ev["lift_captured"], ev["end_time"], ev["lifted"], ev["held"],
        ev["capture_force"], ev["capture_lift"], ev["capture_end"],
      ],
    )
    for key in ("force", "lift", "end"):
      s, flag = self.snap[key], ev[f"capture_{key}"]
      wp.launch(
        kernels.capture_small_kernel,
        dim=self.nworld,
        inputs=[
          flag, d.time, d.qpos, d.qvel, self.finger_qpos, self.finger_dof, self.squeeze_params.timestep, d.xmat,
          self.ids.hand_body, d.site_xpos, self.pad_sites, c["count"], c["point_sum"], c["depth"], self.sq["filtered"],
        ],
        outputs=[
          s["time"], s["finger_q"], s["surface_separation"], s["rotation"], s["pads"], s["count"], s["point_sum"],
          s["filtered"],
        ],
      )
      wp.launch(
        kernels.capture_nodes_kernel, dim=(self.nworld, self.nvert),
        inputs=[flag, d.flexvert_xpos, self.vert_start], outputs=[s["nodes"]],
      )
    if self.squeezed is not None:
      self._capture_squeezed()
    self.solver.record(d, ev["world_phase"], kernels.WORLD_DONE)

  def _capture_fork(self) -> None:
    d, fk, s = self.d, self.fork, self.fork["snap"]
    wp.launch(
      kernels.fork_events_kernel,
      dim=self.nworld,
      inputs=[
        float(self.fork_offset), 0.5 * self.squeeze_params.timestep, d.time, self.ev["world_phase"],
        self.ev["pickup_start"], self.contacts["on_platform"], fk["taken"], fk["off"],
      ],
      outputs=[fk["flag"]],
    )
    wp.launch(
      kernels.capture_small_kernel,
      dim=self.nworld,
      inputs=[
        fk["flag"], d.time, d.qpos, d.qvel, self.finger_qpos, self.finger_dof, self.squeeze_params.timestep,
        d.xmat, self.ids.hand_body, d.site_xpos, self.pad_sites, self.contacts["count"], self.contacts["point_sum"],
        self.contacts["depth"], self.sq["filtered"],
      ],
      outputs=[
        s["time"], s["finger_q"], s["surface_separation"], s["rotation"], s["pads"], s["count"], s["point_sum"],
        s["filtered"],
      ],
    )
    wp.launch(kernels.capture_nodes_kernel, dim=(self.nworld, self.nvert), inputs=[fk["flag"], d.flexvert_xpos, self.vert_start], outputs=[s["nodes"]])
    for name in STATE_ROWS:
      if fk[name].shape[1]:
        wp.launch(kernels.capture_rows_kernel, dim=fk[name].shape, inputs=[fk["flag"], getattr(d, name)], outputs=[fk[name]])

  def _capture_squeezed(self) -> None:
    d, sz, flag = self.d, self.squeezed, self.ev["capture_force"]
    for name in STATE_ROWS:
      if sz[name].shape[1]:
        wp.launch(kernels.capture_rows_kernel, dim=sz[name].shape, inputs=[flag, getattr(d, name)], outputs=[sz[name]])
    wp.launch(kernels.capture_rows_kernel, dim=sz["integral"].shape, inputs=[flag, self.sq["integral"]], outputs=[sz["integral"]])
    wp.launch(
      kernels.capture_contact_points_kernel, dim=d.naconmax,
      inputs=[
        flag, d.nacon, d.naconmax, d.contact.geom, d.contact.flex, d.contact.pos, d.contact.worldid,
        d.contact.type, CONSTRAINT_BIT, self.finger_geoms, self.wgm.grasp.flex_id,
      ],
      outputs=[sz["count"], sz["points"]],
    )

  def _step(self, check: bool) -> None:
    self._control()
    mjw.step(self.m, self.d)
    self._sense()
    self._events(check)

  def _chunk(self, chunk_steps: int) -> None:
    for k in range(chunk_steps):
      self._step(check=(k + 1) % CHECK_EVERY == 0)

  # -- host loop ------------------------------------------------------------------------------
  def run(self, *, chunk_steps: int, capture_graph: bool, bar=None) -> Generator[None, None, int]:
    """Runs until every world finished; returns the OR of all worlds' overflow bits. Yields after
    launching each chunk, before reading the batch back (current Warp device and stream).

    bar: a tqdm bar of finished worlds, advanced at each chunk boundary (None: none).
    """
    mjw.forward(self.m, self.d)
    self._sense()
    # a resumed world is mid-grasp: touching is expected, not an initial collision
    touching = (self.contacts["count"].numpy().sum(axis=1) > 0) & (self.resume is None)
    status = np.where(touching, kernels.STATUS_INITIAL_COLLISION, kernels.STATUS_OK).astype(np.int32)
    self.ev["status"].assign(status)
    self.ev["world_phase"].assign(np.where(touching, kernels.WORLD_DONE, kernels.WORLD_SQUEEZE).astype(np.int32))
    self.ev["end_time"].assign(np.where(touching, 0.0, np.nan).astype(np.float32))
    chunks = ChunkGraphs(self._chunk, capture=capture_graph)
    while True:
      chunk = chunks.next_length(chunk_steps=chunk_steps)
      chunks.launch(chunk)
      self.steps += chunk
      yield
      overflow = int(np.bitwise_or.reduce(read_on_stream(self.d.overflow)))
      if overflow & BUFFER_OVERFLOWS:
        return overflow
      finished = read_on_stream(self.ev["world_phase"]) == kernels.WORLD_DONE
      advance(bar, int(np.count_nonzero(finished)))
      if np.all(finished):
        return overflow
      if self.steps >= self.max_steps:
        raise SimulationError(f"worlds still running after {self.steps} steps, past every protocol time bound")

  def host_arrays(self) -> dict:
    out = {f"ev_{k}": v.numpy() for k, v in self.ev.items()}
    out.update({f"sq_{k}": v.numpy() for k, v in self.sq.items()})
    out.update({f"div_{k}": v.numpy() for k, v in self.div.items()})
    for key, snap in self.snap.items():
      out.update({f"{key}_{k}": v.numpy().astype(np.float64) for k, v in snap.items()})
    out["solver"] = self.solver.summary()
    out["degenerate_contacts"] = self.degenerate_contacts.numpy()
    out["overflow"] = self.d.overflow.numpy()
    out["poses_world"] = self.poses_world
    if self.squeezed is not None:
      out.update({f"sqz_{k}": v.numpy().astype(np.float64) if k != "count" else v.numpy() for k, v in self.squeezed.items()})
    if self.fork_offset is not None:
      for k, v in self.fork.items():
        if k == "snap":
          out.update({f"fork_snap_{j}": a.numpy().astype(np.float64) for j, a in v.items()})
        else:
          out[f"fork_{k}"] = v.numpy().astype(np.float64) if k in STATE_ROWS else v.numpy()
    return out


_REASONS = {
  kernels.STATUS_INITIAL_COLLISION: (GraspStatus.INITIAL_COLLISION, "hand intersects the object at the grasp pose"),
  kernels.STATUS_DROPPED_CONTACT_LOST: (GraspStatus.DROPPED, "a finger lost all contact during pickup"),
  kernels.STATUS_DROPPED_ON_PLATFORM: (GraspStatus.DROPPED, "the object is still on the platform"),
}


def _object_on_pads(rotation: np.ndarray, pads: np.ndarray, com: np.ndarray) -> np.ndarray:
  """As mujoco_c._object_on_pads: object COM relative to the pads' midpoint, pad plane [m], (2,)."""
  return (rotation.T @ (com - pads.mean(axis=0)))[1:]


def _result(wgm: WarpGraspModel, host: dict, w: int, wall_share: float) -> PickupResult:
  gm = wgm.grasp
  cfg = gm.protocol
  code = int(host["ev_status"][w])
  result = PickupResult(status=GraspStatus.OK)
  reached_force = np.isfinite(host["force_time"][w])
  if reached_force:
    _fill_force(gm, host, w, result)
  if code == kernels.STATUS_SIM_FAILED:
    result = PickupResult(
      status=GraspStatus.SIM_FAILED, failure_reason=_divergence_reason(host, w), features=result.features
    )
  elif code == kernels.STATUS_SQUEEZE_TIMEOUT:
    result.status = GraspStatus.SQUEEZE_TIMEOUT
    result.failure_reason = f"force did not converge within {cfg.squeeze.squeeze_timeout:g} s"
  elif code == kernels.STATUS_NO_CONTACT:
    result.status = GraspStatus.NO_CONTACT
    result.failure_reason = squeeze_law.closing_failure_reason(float(host["ev_end_time"][w]), cfg.squeeze)
  elif code in _REASONS:
    result.status, result.failure_reason = _REASONS[code]
    if code == kernels.STATUS_DROPPED_CONTACT_LOST:
      result.pickup_success = 0.0
  if code in (kernels.STATUS_OK, kernels.STATUS_DROPPED_ON_PLATFORM):
    _fill_end(gm, host, w, result)
  end = host["ev_end_time"][w]
  result.sim_time = float(end) if np.isfinite(end) else 0.0
  result.wall_time = wall_share
  result.solver_warnings = int(host["solver"]["saturated_steps"][w])
  return result


def _divergence_reason(host: dict, w: int) -> str:
  code = int(host["ev_diverged"][w])
  if code == kernels.DIVERGED_NONFINITE:
    return "non-finite state (NaN or inf)"
  if code == kernels.DIVERGED_SPEED:
    return f"runaway: a degree of freedom moves at {host['div_speed'][w]:.3g} m/s"
  return f"runaway: object nodes {host['div_spread'][w]:.3g} m from the hand"


def _fill_force(gm: mujoco_c.GraspModel, host: dict, w: int, result: PickupResult) -> None:
  rotation = host["force_rotation"][w]
  pads = host["force_pads"][w]
  at_force = host["force_nodes"][w]
  counts = host["force_count"][w].astype(int)
  centres = host["force_point_sum"][w] / np.maximum(counts, 1)[:, None]
  distal = pads + (FRANKA.distal_edge_z - FRANKA.pad_centre_z) * rotation[:, 2][None]
  features = grasp_features(
    # the device keeps each finger's contact count and point sum: count copies of the mean give
    # grasp_features the same centre and count as the individual points
    contact_points=[np.repeat(centres[f][None], counts[f], axis=0) for f in range(2)],
    object_com=mujoco_c.centre_of_mass(gm, at_force),
    hand_rotation=rotation,
    distal_edge_centres=distal,
    contact_separation=float(host["sq_contact_separation"][w]),
    separation=float(host["force_surface_separation"][w]),
  )
  result.squeeze_time = float(host["force_time"][w])
  mujoco_c.record_at_force(gm, result, features, at_force, force=float(host["force_filtered"][w].sum()))


def _fill_end(gm: mujoco_c.GraspModel, host: dict, w: int, result: PickupResult) -> None:
  result.pickup_success = float(host["ev_held"][w])
  under_gravity = host["end_nodes"][w]
  if host["ev_lift_captured"][w]:
    com0, com = mujoco_c.centre_of_mass(gm, host["lift_nodes"][w]), mujoco_c.centre_of_mass(gm, under_gravity)
    relative0 = _object_on_pads(host["lift_rotation"][w], host["lift_pads"][w], com0)
    relative = _object_on_pads(host["end_rotation"][w], host["end_pads"][w], com)
    result.pickup_slip = float(np.linalg.norm(relative - relative0))
  gravity = stress_summary(gm.material, gm.reference, under_gravity)
  result.arrays.update(
    positions_under_gravity=under_gravity - gm.offset,
    stresses_under_gravity=gravity.von_mises,
    se_under_gravity=np.asarray(gravity.strain_energy),
    gripper_positions_under_gravity=host["end_finger_q"][w].copy(),
  )
  if result.pickup_success:
    result.stress_max = float(gravity.stress_max)
    result.strain_energy = float(gravity.strain_energy)
    result.deformation_max = float(max_deformation(gm.pre_contact_positions, under_gravity))
