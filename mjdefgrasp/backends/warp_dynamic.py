"""MuJoCo Warp backend: the dynamic tests (linear, angular, reorientation), every direction of every
grasp of one test as one batch of N × D worlds.

Semantics are those of `mujoco_c.run_direction`, per world: the world starts from its grasp's
`Fork`, the finger joints are frozen by the `*_finger_lock` joint equalities at the fork's finger
positions (the finger motors keep their fork-time force; the lock carries the difference), the
hand follows `discrete_target` of the test's trajectory, and the run ends when either finger has
lost all contact for longer than `pickup.contact_loss_grace` (failure acceleration: the
acceleration at the start of that stretch) or when the trajectory ends (the cap, timed out).

Per-world conditions on the device:
* Gravity off (linear, angular) and the platform out of play: a separate MuJoCo Warp model of a
  copy of the MjModel with `opt.gravity = 0` and the platform's contype/conaffinity 0 (MuJoCo Warp
  filters collision pairs when the model is put on the device, so the platform's pairs are gone
  rather than masked). Every world of a direction batch runs under the same conditions, so one
  model serves the batch; the C backend flips the same fields on its shared model.
* The finger locks: MuJoCo Warp batches `eq_data` over worlds (leading axis indexed
  `worldid % eq_data.shape[0]`), so the batch's model gets an (nworld, neq) eq_data with each
  world's lock set to its own fork's finger positions: the same constraint rows as in C, not a
  substitute PD.

The trajectory's scalar profile (displacement or angle) is the same for every world at a given
step; its discrete differences are tabulated on the host in float64 and the kernel only rotates
or scales them per world (`warp_kernels.trajectory_kernel`).
"""

from __future__ import annotations

import copy
import dataclasses
import time as wallclock
from collections.abc import Callable, Generator

import mujoco
import numpy as np
import warp as wp

import mujoco_warp as mjw

from mjdefgrasp.backends import mujoco_c
from mjdefgrasp.backends import warp as warp_backend
from mjdefgrasp.backends import warp_kernels as kernels
from mjdefgrasp.backends import warp_moduli
from mjdefgrasp.backends import warp_stress
from mjdefgrasp.dataset.schema import GraspStatus
from mjdefgrasp.elasticity import warp_passive
from mjdefgrasp.elasticity.constitutive import reference_shape
from mjdefgrasp.errors import InputError, SimulationError
from mjdefgrasp.hand.trajectory import jerk_profile, spin_profile
from mjdefgrasp.metrics.deformation import max_deformation, spread
from mjdefgrasp.protocol.config import PickupSuccessRule, ProtocolConfig
from mjdefgrasp.protocol.directions import DIRECTIONS
from mjdefgrasp.protocol.dynamic import DynamicConfig, DynamicTest, failure_acceleration, slip_force
from mjdefgrasp.scene.build import FLEX_NAME, Scene

DirectionResult = mujoco_c.DirectionResult
Fork = mujoco_c.Fork

TESTS = frozenset({"pickup", "reorient", "linear", "angular"})
_DYNAMIC = {"reorient": DynamicTest.REORIENT, "linear": DynamicTest.LINEAR, "angular": DynamicTest.ANGULAR}
# A grasp turned in the fingers touches along more of the object than the settled object did: on
# the tests' 36-node box and the 312-node benchmark box the angular batch overflowed the CCD buffer
# sized from the settled contacts and its re-run needed exactly twice it (Warp's CPU device,
# `python tools/turning_buffers.py --object testbox|box300 --tests angular reorient`). The
# turning tests start there, which saves a re-run of the whole batch; an overflow is still detected
# and re-run as before.
TURNING_CONTACT_FACTOR = 2


def direction_sizes(
  wgm: warp_backend.WarpGraspModel | warp_moduli.Members, test: DynamicTest, *,
  at_least: warp_backend.BufferSizes | None = None,
) -> warp_backend.BufferSizes:
  """Initial buffer sizes of a direction batch of `test`: the model's, with the contact buffers
  of the turning tests (angular, reorientation) scaled by TURNING_CONTACT_FACTOR, and at least
  `at_least` (what an earlier batch of the same battery ended with). For several moduli
  (warp_moduli.Members) the settled contacts are the largest unit's."""
  units = wgm.units if isinstance(wgm, warp_moduli.Members) else (wgm,)
  base = warp_backend.buffer_sizes(units[0].model, settled_contacts=max(u.settled_contacts for u in units))
  if test in (DynamicTest.ANGULAR, DynamicTest.REORIENT):  # constraint rows: those re-runs kept them
    base = dataclasses.replace(base, nconmax=TURNING_CONTACT_FACTOR * base.nconmax, nccdmax=TURNING_CONTACT_FACTOR * base.nccdmax)
  return base.at_least(at_least)


# As in mujoco_c.run_direction: an angle counts as reached within this [rad].
_ANGLE_SLACK = 1e-9


@dataclasses.dataclass(frozen=True, kw_only=True)
class DirectionBatchReport:
  """nworld: worlds of the one batch (grasps × directions); steps: steps run; sizes: buffer sizes
  of the final run; reruns: overflow bitmasks of abandoned runs; wall_time [s]; saturated_steps:
  per world, steps at which the solver stopped at its iteration cap, shape (nworld,);
  solver_iterations: per world, solver iterations summed over its running steps, shape (nworld,);
  mean_solver_iterations: per running world-step; batch_solver_iterations: the largest world's
  iterations summed over steps (what the batch's solve loop ran, see warp.SolverTally);
  running_batch_solver_iterations: the same over the worlds still running at each step;
  peak_memory: device memory high-water mark of the process [bytes] (CUDA mempool; 0 on the CPU);
  solver: the constraint solver it ran; degenerate_contacts: per world, contacts kept out of the
  solve for a non-finite point or normal, summed over steps, shape (nworld,)
  (warp.install_contact_filter)."""

  nworld: int
  steps: int
  sizes: warp_backend.BufferSizes
  reruns: tuple[int, ...]
  wall_time: float
  saturated_steps: np.ndarray
  solver_iterations: np.ndarray
  mean_solver_iterations: float
  batch_solver_iterations: int
  running_batch_solver_iterations: int
  peak_memory: int
  solver: warp_backend.SolverMethod
  degenerate_contacts: np.ndarray


@dataclasses.dataclass(frozen=True, kw_only=True)
class ForkSet:
  """One fork per pose of a battery and where their states are on the device.

  forks: per pose, mujoco_c.Fork or None; states: the batch's fork states on the device (None if
  none was taken); rows: per pose, its row in `states` (−1 where it has no fork).
  """

  forks: list[Fork | None]
  states: warp_backend.DeviceStates | None
  rows: np.ndarray

  @classmethod
  def of(cls, outcome: warp_backend.BatchOutcome, poses: np.ndarray | None = None, count: int | None = None) -> ForkSet:
    """The forks of a batch whose world i is pose poses[i] of `count` (default: world i is pose i)."""
    n = len(outcome.forks) if count is None else count
    poses = np.arange(len(outcome.forks)) if poses is None else np.asarray(poses, dtype=int)
    forks: list[Fork | None] = [None] * n
    rows = np.full(n, -1, dtype=int)
    for world, (pose, fork) in enumerate(zip(poses, outcome.forks)):
      if fork is not None:
        forks[pose], rows[pose] = fork, world
    return cls(forks=forks, states=outcome.fork_states, rows=rows)


def trajectory_table(test: DynamicTest, dynamic: DynamicConfig, timestep: float) -> tuple[np.ndarray, int]:
  """(table (steps, TRAJ_COLUMNS) float64, steps): discrete_target's profile at τ_k = k h.

  steps = ceil(duration / h) as in mujoco_c.run_direction.
  """
  h = float(timestep)
  if test is DynamicTest.REORIENT:
    cfg = dynamic.reorient
    ramp_angle = 0.5 * cfg.angular_speed * cfg.spin_up_time
    duration = cfg.spin_up_time + (cfg.angles[-1] - ramp_angle) / cfg.angular_speed + h
    profile = lambda t: spin_profile(t, cfg.angular_speed, cfg.angles[-1], cfg.spin_up_time)[0]  # noqa: E731
  else:
    cfg = dynamic.linear if test is DynamicTest.LINEAR else dynamic.angular
    duration = cfg.duration
    profile = lambda t: jerk_profile(t, cfg.jerk, cfg.max_acceleration)[0]  # noqa: E731
  steps = int(np.ceil(duration / h))
  tau = np.arange(steps) * h
  x_m, x, x_p = profile(tau - h), profile(tau), profile(tau + h)
  back, ahead = x - x_m, x_p - x
  table = np.zeros((steps, kernels.TRAJ_COLUMNS))
  table[:, kernels.TRAJ_X] = x
  table[:, kernels.TRAJ_V] = back / h
  table[:, kernels.TRAJ_A] = (ahead - back) / h**2
  table[:, kernels.TRAJ_COS] = np.cos(x)
  table[:, kernels.TRAJ_SIN] = np.sin(x)
  table[:, kernels.TRAJ_COS_HALF] = np.cos(0.5 * x)
  table[:, kernels.TRAJ_SIN_HALF] = np.sin(0.5 * x)
  vers = lambda d: 2.0 * np.sin(0.5 * d) ** 2  # noqa: E731  (1 − cos d without cancellation)
  table[:, kernels.TRAJ_V_SIN] = np.sin(back) / h
  table[:, kernels.TRAJ_V_VERS] = vers(back) / h
  table[:, kernels.TRAJ_A_SIN] = (np.sin(ahead) - np.sin(back)) / h**2
  table[:, kernels.TRAJ_A_VERS] = (vers(ahead) + vers(back)) / h**2
  if test is DynamicTest.REORIENT:
    # after step k the time is (k + 1) h; slots [first, last) are the angles reached then
    theta_after = profile(tau + h)
    reached = np.searchsorted(np.asarray(cfg.angles) - _ANGLE_SLACK, theta_after, side="right")
    before = np.concatenate([[0], reached[:-1]])
    table[:, kernels.TRAJ_REC_FIRST] = np.where(reached > before, before, 0)
    table[:, kernels.TRAJ_REC_LAST] = np.where(reached > before, reached, 0)
  return table, steps


def _conditions_model(model: mujoco.MjModel, gm: mujoco_c.GraspModel, test: DynamicTest) -> mujoco.MjModel:
  """A copy of the Warp model with the test's conditions (see the module docstring)."""
  out = copy.copy(model)
  if test is not DynamicTest.REORIENT:
    out.opt.gravity[:] = 0.0
  out.geom_contype[gm.platform_geom] = 0
  out.geom_conaffinity[gm.platform_geom] = 0
  return out


class DirectionChecks:
  """mujoco_c.run_direction's per-step checks of a direction batch: a finite state, the object
  not torn apart, the fingers' loss clocks. One thread per (world, degree of freedom or node),
  then one per world for the decisions; the per-step sums live here, cleared at each launch.

  nq, nv: the model's; vert_start, nvert: the object flex's first vertex and vertex count;
  spread_limit: largest node distance from the nodes' centroid [m]; timestep [s]; grace: how long
  a finger may be off the object before it counts as lost [s].
  """

  def __init__(
    self, nworld: int, *, nq: int, nv: int, vert_start: int, nvert: int, spread_limit: float, timestep: float,
    grace: float,
  ):
    self.nworld, self.vert_start, self.nvert = nworld, vert_start, nvert
    self.width = max(nq, nv, nvert)
    self.spread_limit, self.timestep, self.grace = spread_limit, timestep, grace
    self.nonfinite = wp.zeros(nworld, dtype=int)
    self.centre_sum = wp.zeros(nworld, dtype=wp.vec3)  # [m], shape (nworld,)
    self.largest = wp.zeros(nworld, dtype=float)  # [m], shape (nworld,)

  def launch(
    self, d: mjw.Data, step_counter: wp.array, finger_count: wp.array, *, done: wp.array, diverged: wp.array,
    lost_since: wp.array, loss_time: wp.array, end_step: wp.array, spread: wp.array,
  ) -> None:
    """Checks this step's state; a world that ends gets done, end_step and diverged (or
    loss_time), as direction_events_kernel and object_spread_kernel describe.

    step_counter: the step index, shape (1,); finger_count: contacts per finger, shape (nworld, 2);
    lost_since: when each finger's loss clock started, relative [s], shape (nworld, 2), NaN while
    it holds; loss_time [s], end_step, spread [m]: shape (nworld,).
    """
    n = self.nworld
    wp.launch(kernels.clear_direction_checks_kernel, dim=n, inputs=[self.nonfinite, self.centre_sum, self.largest])
    wp.launch(
      kernels.direction_state_kernel, dim=(n, self.width),
      inputs=[done, d.qpos, d.qvel, d.flexvert_xpos, self.vert_start, self.nvert], outputs=[self.nonfinite, self.centre_sum],
    )
    wp.launch(
      kernels.node_spread_kernel, dim=(n, self.nvert),
      inputs=[done, d.flexvert_xpos, self.vert_start, self.nvert, self.centre_sum], outputs=[self.largest],
    )
    wp.launch(
      kernels.object_spread_kernel, dim=n, inputs=[step_counter, self.largest, self.spread_limit, lost_since],
      outputs=[done, diverged, loss_time, end_step, spread],
    )
    wp.launch(
      kernels.direction_events_kernel, dim=n, inputs=[step_counter, self.timestep, self.grace, self.nonfinite, finger_count],
      outputs=[done, diverged, lost_since, loss_time, end_step],
    )


class _DirectionBatch:
  """One attempt of one test's batch (current Warp device)."""

  def __init__(
    self, wgm: warp_backend.WarpGraspModel, forks: list[Fork], directions: np.ndarray, test: DynamicTest,
    dynamic: DynamicConfig, sizes: warp_backend.BufferSizes, *, iterations: int | None, tolerance: float | None,
    solver: warp_backend.SolverMethod | str | None = None, device_states: warp_backend.DeviceStates | None = None,
    sources: np.ndarray | None = None, graph_conditional: bool | None = None,
    members: warp_moduli.Members | None = None,
  ):
    gm = wgm.grasp
    ids = gm.hand
    self.wgm, self.test = wgm, test
    n = self.nworld = len(forks) * len(directions)
    grasp_of = np.repeat(np.arange(len(forks)), len(directions))
    # members name each fork's unit; a direction world is its fork's
    self.members = (members or warp_moduli.Members.single(wgm, len(forks))).select(grasp_of)
    axis = np.tile(DIRECTIONS[directions], (len(forks), 1))
    cmodel = _conditions_model(warp_backend.with_solver(wgm.model, solver), gm, test)
    self.m = warp_backend.put_warp_model(cmodel)
    warp_backend.set_solver_options(self.m, iterations=iterations, tolerance=tolerance, graph_conditional=graph_conditional)
    self.members.install(self.m, cmodel)
    warp_passive.install_warp_passive(self.m, cmodel, gm.material, flex_name=FLEX_NAME)
    self.degenerate_contacts = warp_backend.install_contact_filter(self.m, n)
    # per-world finger locks: eq_data batched over worlds
    eq_data = np.tile(cmodel.eq_data[None], (n, 1, 1))
    finger_q = np.array([f.finger_positions for f in forks])[grasp_of]
    for lock, adr, k in zip(ids.finger_locks, ids.finger_qpos, range(2)):
      eq_data[:, lock, 0] = finger_q[:, k] - cmodel.qpos0[adr]
    self.m.eq_data = wp.array(eq_data.astype(np.float32), dtype=self.m.eq_data.dtype)

    self.d = warp_backend.put_batch(cmodel, wgm.settled, n, sizes)
    if device_states is not None:
      self._gather(device_states, np.asarray(sources)[grasp_of])
    else:
      host = mujoco.MjData(gm.model)
      states = {name: [] for name in warp_backend.STATE_ROWS}
      times = []
      for f in forks:
        mujoco.mj_setState(gm.model, host, f.state, mujoco_c._STATE)
        for name in states:
          states[name].append(getattr(host, name).copy())
        times.append(host.time)
      for name, rows in states.items():
        if getattr(self.d, name).shape[1]:
          getattr(self.d, name).assign(np.asarray(rows)[grasp_of].astype(np.float32))
      self.d.time.assign(np.asarray(times)[grasp_of].astype(np.float32))
    eq_active = np.zeros((n, cmodel.neq), dtype=bool)
    eq_active[:, ids.finger_locks] = True
    self.d.eq_active.assign(eq_active)

    vec = lambda a: wp.array(np.asarray(a, dtype=np.float32), dtype=wp.vec3)  # noqa: E731
    poses = np.array([f.hand_pose for f in forks])[grasp_of]
    pivots = np.array([f.fingertip_midpoint if test is DynamicTest.ANGULAR else f.object_com for f in forks])[grasp_of]
    self.pose0_pos, self.pose0_quat = vec(poses[:, :3]), wp.array(poses[:, 3:].astype(np.float32), dtype=wp.vec4)
    self.axis, self.pivot = vec(axis), vec(pivots)
    self.motion = kernels.MOTION_TRANSLATE if test is DynamicTest.LINEAR else kernels.MOTION_ROTATE
    self.timestep = float(cmodel.opt.timestep)
    table, self.max_steps = trajectory_table(test, dynamic, self.timestep)
    self.table = wp.array(table.astype(np.float32), dtype=float)
    self.slots = len(dynamic.reorient.angles)
    self.grace = float(gm.protocol.pickup.contact_loss_grace)
    self.ids = ids
    # its target is the trajectory kernel's output
    self.hand = warp_backend.HandDrive(cmodel, gm, n, force_scale=self.members.force_scale())
    self.target, self.contacts = self.hand.target, self.hand.contacts
    self.vert_start = int(cmodel.flex_vertadr[gm.flex_id])
    self.nvert = int(cmodel.flex_vertnum[gm.flex_id])
    self.step_counter = wp.zeros(1, dtype=int)
    self.done = wp.zeros(n, dtype=int)
    self.solver = warp_backend.SolverTally(n, int(self.m.opt.iterations), warp_backend.solver_method(cmodel))
    self.diverged = wp.zeros(n, dtype=int)
    self.rest_spread = float(spread(gm.reference.nodes))
    self.spread_limit = float(gm.protocol.divergence.max_spread) * self.rest_spread
    self.spread = wp.zeros(n, dtype=float)
    self.checks = DirectionChecks(
      n, nq=int(cmodel.nq), nv=int(cmodel.nv), vert_start=self.vert_start, nvert=self.nvert,
      spread_limit=self.spread_limit, timestep=self.timestep, grace=self.grace,
    )
    self.lost_since = wp.array(np.full((n, 2), np.nan, dtype=np.float32), dtype=float)
    self.loss_time = wp.array(np.full(n, np.nan, dtype=np.float32), dtype=float)
    self.end_step = wp.zeros(n, dtype=int)
    self.nodes = wp.array(np.full((n, self.slots, self.nvert, 3), np.nan, dtype=np.float32), dtype=wp.vec3)
    self.steps = 0

  def _gather(self, states: warp_backend.DeviceStates, rows: np.ndarray) -> None:
    """State forking on the device: world i starts from row rows[i] of `states`."""
    index = wp.array(rows.astype(np.int32), dtype=int)
    for name in warp_backend.STATE_ROWS:
      dst = getattr(self.d, name)
      if dst.shape[1]:
        wp.launch(kernels.gather_rows_float_kernel, dim=dst.shape, inputs=[states.rows[name], index], outputs=[dst])
    wp.launch(kernels.gather_float_kernel, dim=self.nworld, inputs=[states.time, index], outputs=[self.d.time])

  def _step(self) -> None:
    m, d, t = self.m, self.d, self.target
    mjw.kinematics(m, d)
    wp.launch(
      kernels.trajectory_kernel, dim=self.nworld,
      inputs=[self.motion, self.table, self.step_counter, self.pose0_pos, self.pose0_quat, self.axis, self.pivot],
      outputs=[t["pos"], t["quat"], t["linvel"], t["angvel"], t["linacc"], t["angacc"]],
    )
    self.hand.control(d)
    mjw.step(m, d)
    self.hand.sense(m, d)
    self.solver.record(d, self.done, 1)
    self.checks.launch(
      d, self.step_counter, self.contacts["count"],
      done=self.done, diverged=self.diverged, lost_since=self.lost_since, loss_time=self.loss_time,
      end_step=self.end_step, spread=self.spread,
    )
    if self.test is DynamicTest.REORIENT:
      wp.launch(
        kernels.record_nodes_kernel, dim=(self.nworld, self.nvert),
        inputs=[self.table, self.step_counter, self.done, d.flexvert_xpos, self.vert_start], outputs=[self.nodes],
      )
      wp.launch(
        kernels.finish_recording_kernel, dim=self.nworld,
        inputs=[self.table, self.step_counter, self.slots, self.done], outputs=[self.end_step],
      )
    wp.launch(kernels.tick_kernel, dim=1, inputs=[self.step_counter])

  def _chunk(self, count: int) -> None:
    for _ in range(count):
      self._step()

  def run(self, *, chunk_steps: int, capture_graph: bool, bar=None) -> Generator[None, None, int]:
    """Runs until every world is done or the trajectory ends; returns the OR of the worlds'
    overflow bits. Yields after launching each chunk, as warp._Batch.run."""
    mjw.forward(self.m, self.d)
    chunks = warp_backend.ChunkGraphs(self._chunk, capture=capture_graph)
    while self.steps < self.max_steps:
      chunk = chunks.next_length(chunk_steps=chunk_steps, steps_left=self.max_steps - self.steps)
      chunks.launch(chunk)
      self.steps += chunk
      yield
      overflow = int(np.bitwise_or.reduce(warp_backend.read_on_stream(self.d.overflow)))
      if overflow & warp_backend.BUFFER_OVERFLOWS:
        return overflow
      done = warp_backend.read_on_stream(self.done) != 0
      warp_backend.advance(bar, int(np.count_nonzero(done)))
      if np.all(done):
        break
    return int(np.bitwise_or.reduce(self.d.overflow.numpy()))


def direction_batch_steps(
  scene: Scene | warp_backend.WarpGraspModel | warp_moduli.Members,
  forks: list[Fork],
  test: DynamicTest,
  protocol: ProtocolConfig = ProtocolConfig(),
  *,
  dynamic: DynamicConfig = DynamicConfig(),
  device: str = "cuda",
  directions: np.ndarray | None = None,
  sizes: warp_backend.BufferSizes | None = None,
  chunk_steps: int = 50,
  capture_graph: bool = True,
  iterations: int | None = None,
  tolerance: float | None = None,
  solver: warp_backend.SolverMethod | str | None = None,
  device_states: warp_backend.DeviceStates | None = None,
  sources: np.ndarray | None = None,
  progress: str | None = None,
  graph_conditional: bool | None = None,
) -> Generator[None, None, tuple[list[dict[int, DirectionResult]], DirectionBatchReport]]:
  """Every direction of `test` from every fork, as len(forks) × len(directions) worlds of one batch.

  Returns, per fork, {direction: DirectionResult} (mujoco_c.run_direction's result per world),
  and the batch report. directions: indices into DIRECTIONS (default: all 16); iterations,
  tolerance, solver: as in warp.simulate_pickup_batch. device_states, sources: the forks' states on the
  device (a pickup batch's BatchOutcome.fork_states) and each fork's row there; the worlds are
  then seeded on the device (state forking, no host round trip) and `forks` supply only the
  small per-fork data (hand pose, pivots, finger positions). progress: show a bar of finished
  worlds with this description (None: no bar). graph_conditional, capture_graph: as in
  warp.pickup_batch_steps. scene as warp_moduli.Members: each fork's unit (one per fork), the
  batch running the reference unit's model (warp.pickup_batch_steps).
  As a generator it yields after launching each chunk; run_direction_batch runs it to its end.
  """
  if not forks:
    raise InputError("run_direction_batch needs at least one fork")
  directions = np.arange(len(DIRECTIONS)) if directions is None else np.asarray(directions, dtype=int)
  if directions.ndim != 1 or len(directions) == 0 or np.any((directions < 0) | (directions >= len(DIRECTIONS))):
    raise InputError(f"directions must be indices in [0, {len(DIRECTIONS)}), got {directions}")
  if iterations is not None and iterations < 1:
    raise InputError(f"solver iterations must be >= 1, got {iterations}")
  device = warp_backend.resolve_device(device)
  if device_states is not None:
    if sources is None or len(sources) != len(forks):
      raise InputError("device_states need one source row per fork")
    if device_states.device != device:
      raise InputError(f"the fork states are on {device_states.device}, the batch runs on {device}")
  members = warp_backend.as_members(scene, protocol, len(forks))
  wgm = members.reference_unit
  sizes = sizes or direction_sizes(members, test)
  started = wallclock.perf_counter()
  reruns = []
  bar = warp_backend.progress_bar(progress, len(forks) * len(directions))
  for _ in range(warp_backend.MAX_RERUNS + 1):
    warp_backend.advance(bar, 0)
    batch = _DirectionBatch(
      wgm, forks, directions, test, dynamic, sizes, iterations=iterations, tolerance=tolerance, solver=solver,
      device_states=device_states, sources=sources, graph_conditional=graph_conditional, members=members,
    )
    overflow = yield from batch.run(
      chunk_steps=chunk_steps, capture_graph=capture_graph, bar=bar,
    )
    if not overflow & warp_backend.BUFFER_OVERFLOWS:
      break
    reruns.append(int(overflow))
    sizes = sizes.grown(int(overflow), current_nnz=batch.d.njmax_nnz)
  else:
    raise SimulationError(f"MuJoCo Warp buffers still overflow (bits {overflow:#x}) in the {test.value} batch")
  if bar is not None:
    bar.close()
  wall = wallclock.perf_counter() - started
  results = _direction_results(batch, forks, directions, test, dynamic, wall)
  report = DirectionBatchReport(
    nworld=batch.nworld, steps=batch.steps, sizes=sizes, reruns=tuple(reruns), wall_time=wall,
    **batch.solver.summary(),
    peak_memory=int(wp.get_mempool_used_mem_high(device)) if device == "cuda" else 0,
    degenerate_contacts=batch.degenerate_contacts.numpy(),
  )
  return results, report


run_direction_batch = warp_backend.driven(direction_batch_steps)


def _direction_results(batch: _DirectionBatch, forks, directions, test, dynamic, wall) -> list[dict[int, DirectionResult]]:
  members = batch.members
  loss = batch.loss_time.numpy().astype(np.float64)
  diverged = batch.diverged.numpy()
  ratio = batch.spread.numpy().astype(np.float64) / batch.rest_spread
  end_step = batch.end_step.numpy()
  nodes = von_mises = None
  if test is DynamicTest.REORIENT:
    nodes = batch.nodes.numpy().astype(np.float64)
    # on the device: on the host, NumPy's stress of 4 states per world took 8.9 s of a 76.4 s battery
    gm = batch.wgm.grasp
    von_mises = warp_stress.element_von_mises(gm.material, reference_shape(gm.reference), batch.nodes)
    # at a fixed Poisson's ratio the stress of a shape is linear in E: the reference modulus's
    # stress times E / E_ref is each world's own unit's
    von_mises = von_mises * (1.0 / members.scale())[:, None, None]
  share = wall / batch.nworld
  out = []
  for g in range(len(forks)):
    runs = {}
    for j, k in enumerate(directions):
      w = g * len(directions) + j
      gm = members.unit(w).grasp
      result = DirectionResult(test=test, direction=int(k))
      steps = int(end_step[w]) if end_step[w] else batch.steps
      result.sim_time = steps * batch.timestep
      result.wall_time = share
      if diverged[w]:
        result.diverged = True
        result.failure_reason = (
          f"runaway: the object spread to {ratio[w]:.3g} times its rest size" if diverged[w] == kernels.DIVERGED_TORN
          else "non-finite state (NaN or inf)"
        )
      if test is DynamicTest.REORIENT:
        slots = nodes[w]
        result.positions = slots - gm.offset
        reached = np.all(np.isfinite(slots), axis=(-2, -1))
        result.stresses = np.where(reached[:, None], von_mises[w], np.nan)
        result.deformation = np.full(batch.slots, np.nan)
        result.deformation[reached] = max_deformation(gm.pre_contact_positions, slots[reached])
        if not diverged[w] and np.isfinite(loss[w]):
          result.failure_reason = "the object slipped out during reorientation"
      elif not diverged[w]:
        cfg = dynamic.linear if test is DynamicTest.LINEAR else dynamic.angular
        result.failure_acceleration, result.timed_out = failure_acceleration(float(loss[w]), cfg)
      runs[int(k)] = result
    out.append(runs)
  return out


def reorient_fork_steps(
  wgm: warp_backend.WarpGraspModel | warp_moduli.Members,
  outcome: warp_backend.BatchOutcome,
  poses_mesh: np.ndarray,
  protocol: ProtocolConfig,
  *,
  dynamic: DynamicConfig = DynamicConfig(),
  device: str = "cuda",
  chunk_steps: int = 50,
  iterations: int | None = None,
  tolerance: float | None = None,
  solver: warp_backend.SolverMethod | str | None = None,
  progress: bool = False,
  graph_conditional: bool | None = None,
) -> Generator[None, None, tuple[ForkSet, warp_backend.BatchReport | None]]:
  """The reorientation test's forks, one batch: mujoco_c._reorient_fork on the device.

  Every grasp whose pickup is OK restarts from its captured F_p-converged state (outcome from
  simulate_pickup_batch(capture_squeezed=True)), the squeeze target raised to F_slip (slip_force
  from its contact patch at F_p, on the host: a phase boundary), squeezes until it converges
  again, lifts, and is forked fork_delay after the platform's lowest point. Returns the forks per
  pose (None where the pickup failed, the raised squeeze did not converge or the object dropped)
  with their device states, and the batch's report (None when no grasp was OK). wgm as
  warp_moduli.Members: the pickup batch's (one unit per world of `outcome`).
  As a generator it yields after launching each chunk; reorient_forks runs it to its end.
  """
  if outcome.squeezed is None:
    raise InputError("reorient_forks needs the pickup batch's squeezed states (capture_squeezed=True)")
  members, sq = warp_backend.as_members(wgm, protocol, len(outcome.results)), outcome.squeezed
  worlds = np.array([w for w, r in enumerate(outcome.results) if r.status is GraspStatus.OK], dtype=int)
  if not len(worlds):
    n = len(outcome.results)
    return ForkSet(forks=[None] * n, states=None, rows=np.full(n, -1, dtype=int)), None
  gravity = float(np.linalg.norm(members.reference_unit.grasp.model.opt.gravity))
  units = [members.unit(w).grasp for w in worlds]
  f_slip = np.array([
    slip_force(
      contact_points=sq.contact_points[w],
      object_com=mujoco_c.centre_of_mass(gm, outcome.results[w].arrays["positions_at_force"]) + gm.offset,
      closing_axis=sq.closing_axis[w],
      mass=gm.mass, gravity=gravity, friction=gm.material.friction, target_force=gm.target_force,
      config=dynamic.reorient,
    )
    for w, gm in zip(worlds, units)
  ])
  resume = warp_backend.Resume(
    squeezed=sq, worlds=worlds, target_force=f_slip, previous_target=np.array([gm.target_force for gm in units]),
  )
  raised = yield from warp_backend.pickup_batch_steps(
    members.select(worlds), np.asarray(poses_mesh, dtype=np.float64)[worlds], protocol, device=device, chunk_steps=chunk_steps,
    iterations=iterations, tolerance=tolerance, solver=solver, fork_delay=dynamic.fork_delay, resume=resume,
    hold_time=dynamic.fork_delay, progress="reorientation forks" if progress else None, graph_conditional=graph_conditional,
  )
  return ForkSet.of(raised, worlds, len(outcome.results)), raised.report


reorient_forks = warp_backend.driven(reorient_fork_steps)


def battery_steps(
  scene: Scene | warp_backend.WarpGraspModel | warp_moduli.Members,
  poses_mesh: np.ndarray,
  protocol: ProtocolConfig = ProtocolConfig(),
  *,
  tests: set[str] | frozenset[str] = TESTS,
  dynamic: DynamicConfig = DynamicConfig(),
  device: str = "cuda",
  directions: np.ndarray | None = None,
  chunk_steps: int = 50,
  iterations: int | None = None,
  tolerance: float | None = None,
  solver: warp_backend.SolverMethod | str | None = None,
  progress: bool = False,
  on_batch: Callable[[str, object], None] | None = None,
  graph_conditional: bool | None = None,
) -> Generator[
  None, None,
  tuple[list[warp_backend.PickupResult], dict[tuple[int, str], dict[int, DirectionResult]], dict[str, object]],
]:
  """Squeeze + pickup of N poses (one batch of N worlds), then each dynamic test as one batch of
  N × 16 worlds from the grasps' forks.

  Returns (PickupResult per pose, {(grasp index, test name): {direction: DirectionResult}},
  {batch name: its report}: "pickup" and "reorient_fork" (warp.BatchReport) and each dynamic
  test's name (DirectionBatchReport), for the batches that ran); a
  (grasp, test) key exists only where the grasp's fork for that test exists (mujoco_c.run_grasp's
  fork is not None), which is what api._dynamic_outcome's `pickup_ok` is.

  The pickup always runs its full hold (its metrics are filled even without "pickup" in tests);
  the acceleration fork is captured on the device during that hold. The reorientation forks come
  from a second batch resumed from the F_p-converged states (reorient_forks); nothing is
  simulated twice.
  directions: a subset of direction indices (tests); iterations, tolerance, solver: as in
  warp.simulate_pickup_batch; graph_conditional: as in warp.pickup_batch_steps; progress: a bar
  of finished worlds per batch on stderr;
  on_batch: called with (batch name, its report) as each batch ends, so a caller that is killed
  mid-battery (a benchmark under a time limit) still has the batches that finished.
  scene as warp_moduli.Members: several moduli of one object in each batch, pose w a grasp of unit
  `of_world[w]` (the pickup's worlds; the direction batches take each fork's unit).
  As a generator it yields after launching each chunk of each batch, so several batteries can
  run side by side (warp.run_concurrently); run_battery_batch runs it to its end.
  """
  report_batch = on_batch or (lambda name, report: None)
  tests = frozenset(tests)
  if not tests or not tests <= TESTS:
    raise InputError(f"tests must be a non-empty subset of {sorted(TESTS)}, got {sorted(tests)}")
  dynamic_tests = [t for t in ("linear", "angular", "reorient") if t in tests]
  if dynamic_tests and protocol.pickup.success_rule is PickupSuccessRule.REFERENCE_STEPS:
    raise InputError("dynamic tests on the warp backend need the paper's hold rule (the reference rule ends a world before its fork)")
  device = warp_backend.resolve_device(device)
  wgm = warp_backend.as_members(scene, protocol, len(poses_mesh))
  acceleration = [t for t in dynamic_tests if t != "reorient"]
  outcome = yield from warp_backend.pickup_batch_steps(
    wgm, poses_mesh, protocol, device=device, chunk_steps=chunk_steps, iterations=iterations, tolerance=tolerance,
    solver=solver, fork_delay=dynamic.fork_delay if acceleration else None, capture_squeezed="reorient" in tests,
    progress="squeeze + pickup" if progress else None, graph_conditional=graph_conditional,
  )
  results = outcome.results
  reports: dict[str, object] = {"pickup": outcome.report}
  report_batch("pickup", outcome.report)
  forks: dict[str, ForkSet] = {t: ForkSet.of(outcome) for t in acceleration}
  if "reorient" in tests:
    forks["reorient"], report = yield from reorient_fork_steps(
      wgm, outcome, poses_mesh, protocol, dynamic=dynamic, device=device, chunk_steps=chunk_steps,
      iterations=iterations, tolerance=tolerance, solver=solver, progress=progress, graph_conditional=graph_conditional,
    )
    if report is not None:
      reports["reorient_fork"] = report
      report_batch("reorient_fork", report)
  runs: dict[tuple[int, str], dict[int, DirectionResult]] = {}
  needed = None  # the largest sizes a direction batch ended with: later ones start there
  for name in dynamic_tests:
    fork_set = forks[name]
    grasps = [i for i, f in enumerate(fork_set.forks) if f is not None]
    if not grasps:
      continue
    # seeded on the device from the fork states the batch left there (state forking)
    per_grasp, reports[name] = yield from direction_batch_steps(
      wgm.select(grasps), [fork_set.forks[i] for i in grasps], _DYNAMIC[name], protocol, dynamic=dynamic, device=device,
      directions=directions, chunk_steps=chunk_steps, iterations=iterations, tolerance=tolerance, solver=solver,
      device_states=fork_set.states, sources=fork_set.rows[grasps], progress=f"{name} directions" if progress else None,
      sizes=direction_sizes(wgm, _DYNAMIC[name], at_least=needed), graph_conditional=graph_conditional,
    )
    needed = reports[name].sizes.at_least(needed)
    report_batch(name, reports[name])
    for i, result in zip(grasps, per_grasp):
      runs[(i, name)] = result
  return results, runs, reports


run_battery_batch = warp_backend.driven(battery_steps)
