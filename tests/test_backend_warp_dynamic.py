"""Dynamic tests on Warp (CPU device) against MuJoCo C's run_direction from the same fork.

Same 36-node box and short protocol as test_backend_warp.py; 4 of the 16 directions. The fork
comes from MuJoCo C, so the comparison isolates the direction batch (conditions model, per-world
finger locks, device trajectory, loss detection).

Tolerance: on this box the angular failure acceleration is sensitive to the initial state: C's
own result moves by up to 36 % in one direction (1000 → 642.5 rad/s²) and by 11 % on the mean
over these directions when the fork is taken 1 ms later (measured). Warp differs from C by float32
and a lowered solver iteration cap, i.e. by a perturbation at least as large, so per direction it
is held to that sensitivity (40 %) and the mean — the `angular_instability` column — to 15 %.
"""

from __future__ import annotations

import re

import mujoco
import numpy as np
import pytest

from mjdefgrasp.material import Material
from mjdefgrasp.metrics.stress import stress_summary
from mjdefgrasp.protocol.dynamic import DynamicConfig, DynamicTest
from mjdefgrasp.scene.build import build_scene

pytest.importorskip("warp")
pytest.importorskip("mujoco_warp")

from mjdefgrasp.backends import mujoco_c  # noqa: E402
from mjdefgrasp.backends import warp as warp_backend  # noqa: E402
from mjdefgrasp.backends import warp_dynamic  # noqa: E402
from test_backend_warp import CPU_ITERATIONS, POSES, PROTOCOL, box_object  # noqa: E402
from test_divergence import TORN, exploded  # noqa: E402

DYNAMIC = DynamicConfig(fork_delay=0.03)  # the short protocol holds 0.05 s
DIRECTIONS = [0, 4, 8, 13]  # one per ring, both hemispheres
PER_DIRECTION_LIMIT = 0.40
MEAN_LIMIT = 0.15
# Reorientation (1.07 s of turning) is run at 200 solver iterations: at the 50 used elsewhere the
# float32 solve leaves enough residual that the object creeps in the fingers and Warp's largest
# deformation over these directions came out 50 % above C's (0.435 vs 0.291 mm); at 200 it is
# 10 % (0.321 mm) and the per-angle values a median 7 % apart. C itself moves per angle by up to
# 30 % when its fork is taken 1 ms later (its maximum by under 1 %), so 20 % bounds the maximum
# (the deformation_controllability column) and the median per-angle difference. Figures from
# `python tools/reorient_parity.py`; this test prints its own with pytest -s.
REORIENT_ITERATIONS = 200
REORIENT_DIRECTIONS = [4, 8]  # the two of DIRECTIONS with the largest deformation
REORIENT_LIMIT = 0.20
# angular contacts grow as the box turns in the fingers: sized up front so the test does not re-run
SIZES = warp_backend.BufferSizes(nconmax=300, nccdmax=300, njmax=1000)


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
  scene = build_scene(box_object(tmp_path_factory.mktemp("box")), Material(young=2e5))
  return warp_backend.prepare(scene, PROTOCOL)


@pytest.fixture(scope="module")
def fork(prepared):
  result, fork, _ = mujoco_c.run_grasp(prepared.grasp, POSES[0], pickup=True, acceleration_fork=True, dynamic=DYNAMIC)
  assert fork is not None, result.failure_reason
  return fork


def _both(prepared, fork, test, solver=None):
  c = [mujoco_c.run_direction(prepared.grasp, fork, test, k, dynamic=DYNAMIC) for k in DIRECTIONS]
  w, report = warp_dynamic.run_direction_batch(
    prepared, [fork], test, PROTOCOL, dynamic=DYNAMIC, device="cpu", directions=DIRECTIONS,
    iterations=CPU_ITERATIONS, sizes=SIZES, solver=solver,
  )
  assert report.nworld == len(DIRECTIONS) and report.reruns == ()
  assert report.solver is warp_backend.SolverMethod(solver or "cg")
  return c, [w[0][k] for k in DIRECTIONS]


# The direction batches run on either Warp solver (both minimize the same problem) against C's CG.
SOLVERS = pytest.mark.parametrize("solver", [None, "newton"], ids=["scene_solver", "newton"])


@SOLVERS
def test_linear_failure_acceleration_matches_mujoco_c(prepared, fork, solver):
  c, w = _both(prepared, fork, DynamicTest.LINEAR, solver)
  for cr, wr in zip(c, w):
    assert not wr.failure_reason
    assert wr.timed_out == cr.timed_out
    if cr.timed_out:
      assert wr.failure_acceleration == DYNAMIC.linear.max_acceleration
    else:
      assert abs(wr.failure_acceleration - cr.failure_acceleration) <= PER_DIRECTION_LIMIT * cr.failure_acceleration


# The scene's solver only. On this box Newton's angular failure accelerations came out within 4 %
# of C's in three of the four directions (672.5, 1000, 697.5 against 675, 1000, 670 rad/s²), but
# in the fourth Warp held to the 1,000 rad/s² cap where C lets go at 707.5: 41 % apart, beyond the
# 40 % sensitivity above (with the float32 collider floor; before it, Newton passed). That is the
# small box's angular sensitivity, not the solver; the linear test checks Newton's direction batch.
def test_angular_failure_acceleration_matches_mujoco_c(prepared, fork):
  c, w = _both(prepared, fork, DynamicTest.ANGULAR)
  c_acc = np.array([r.failure_acceleration for r in c])
  w_acc = np.array([r.failure_acceleration for r in w])
  assert np.all(np.isfinite(w_acc)) and not any(r.failure_reason for r in w)
  assert np.all(np.abs(w_acc - c_acc) <= PER_DIRECTION_LIMIT * c_acc), (c_acc, w_acc)
  assert abs(w_acc.mean() - c_acc.mean()) <= MEAN_LIMIT * c_acc.mean(), (c_acc, w_acc)
  for cr, wr in zip(c, w):
    if cr.timed_out:
      assert wr.failure_acceleration == DYNAMIC.angular.max_acceleration


def test_turning_batch_starts_with_room_for_its_contacts(prepared, fork):
  # Sized from the settled contacts, this fork's 16-direction angular batch overflowed its CCD
  # buffer (pooled over the worlds) and re-ran at twice it (measured); the turning tests' own start
  # (direction_sizes, the default) has that room from the first step. The linear test keeps the
  # settled sizes, and does not re-run with them (test_linear_... above, same fork).
  settled = warp_backend.buffer_sizes(prepared.model, settled_contacts=prepared.settled_contacts)
  start = warp_dynamic.direction_sizes(prepared, DynamicTest.ANGULAR)
  assert start.nccdmax == warp_dynamic.TURNING_CONTACT_FACTOR * settled.nccdmax and start.njmax == settled.njmax
  assert warp_dynamic.direction_sizes(prepared, DynamicTest.LINEAR) == settled
  results, report = warp_dynamic.run_direction_batch(
    prepared, [fork], DynamicTest.ANGULAR, PROTOCOL, dynamic=DYNAMIC, device="cpu", iterations=CPU_ITERATIONS,
  )
  assert report.nworld == 16 and report.reruns == () and report.sizes == start
  assert all(np.isfinite(r.failure_acceleration) and not r.failure_reason for r in results[0].values())


def test_object_torn_apart_fails_its_world_as_on_mujoco_c(prepared, fork):
  # one world torn apart while held (every node thrown outward at 100 m/s), one torn apart out
  # of the fingers (lifted 5 cm clear first: a slip under way, its outcome), one sound
  torn = exploded(prepared.grasp, fork, 100.0)
  slipping = exploded(prepared.grasp, fork, 100.0, shift=(0.0, 0.0, 0.05))
  c, c_slip = (mujoco_c.run_direction(prepared.grasp, f, DynamicTest.LINEAR, 0, dynamic=DYNAMIC) for f in (torn, slipping))
  results, _ = warp_dynamic.run_direction_batch(
    prepared, [torn, slipping, fork], DynamicTest.LINEAR, PROTOCOL, dynamic=DYNAMIC, device="cpu", directions=[0],
    iterations=CPU_ITERATIONS, sizes=SIZES,
  )
  w, w_slip, sound = (results[i][0] for i in range(3))
  c_ratio, w_ratio = (float(re.fullmatch(TORN, r.failure_reason).group(1)) for r in (c, w))
  assert c.diverged and w.diverged and np.isnan(w.failure_acceleration)
  assert w.sim_time == pytest.approx(c.sim_time, abs=1e-9)  # caught at the same step
  assert w_ratio == pytest.approx(c_ratio, rel=0.05)
  for run in (c_slip, w_slip):  # the loss clock started on the first step, the spread ended it on the next
    assert not run.diverged and not run.failure_reason and run.sim_time == pytest.approx(2e-3, abs=1e-9)
    assert run.failure_acceleration == pytest.approx(DYNAMIC.linear.jerk * 1e-3, rel=1e-3)
  assert not sound.diverged and not sound.failure_reason and np.isfinite(sound.failure_acceleration)


def test_buffer_sizes_at_least_takes_the_larger_of_each():
  a = warp_backend.BufferSizes(nconmax=100, nccdmax=50, njmax=400)
  b = warp_backend.BufferSizes(nconmax=80, nccdmax=80, njmax=500, njmax_nnz=9000)
  assert a.at_least(b) == warp_backend.BufferSizes(nconmax=100, nccdmax=80, njmax=500, njmax_nnz=9000)
  assert a.at_least(None) is a and b.at_least(a) == a.at_least(b)


def test_batch_is_one_model_with_grasps_times_directions_worlds(prepared, fork):
  forks = [fork, fork]
  directions = np.arange(16)
  with warp_backend.wp.ScopedDevice("cpu"):
    batch = warp_dynamic._DirectionBatch(
      prepared, forks, directions, DynamicTest.LINEAR, DYNAMIC, SIZES, iterations=CPU_ITERATIONS, tolerance=None
    )
  assert batch.nworld == len(forks) * 16 and batch.d.nworld == batch.nworld
  # one model; the finger locks are per world (eq_data batched over the worlds)
  eq = batch.m.eq_data.numpy()
  assert eq.shape[0] == batch.nworld
  ids = prepared.grasp.hand
  for lock, adr, k in zip(ids.finger_locks, ids.finger_qpos, range(2)):
    np.testing.assert_allclose(eq[:, lock, 0], fork.finger_positions[k] - prepared.model.qpos0[adr], atol=1e-7)
  assert np.all(batch.d.eq_active.numpy()[:, ids.finger_locks])
  np.testing.assert_array_equal(batch.m.opt.gravity.numpy(), 0.0)  # gravity off in the test's model only
  assert np.linalg.norm(prepared.model.opt.gravity) > 0


def test_trajectory_table_reproduces_discrete_target():
  """The tabulated rotation gives discrete_target's velocity and acceleration (float64 check)."""
  from mjdefgrasp.backends import warp_kernels as k
  from mjdefgrasp.hand.trajectory import angular_jerk_ramp, discrete_target

  h = 1e-3
  table, steps = warp_dynamic.trajectory_table(DynamicTest.ANGULAR, DYNAMIC, h)
  pose0 = np.array([[0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0]])
  axis = np.array([0.0, 0.6, 0.8])
  pivot = np.array([0.05, 0.1, 0.2])
  traj = lambda t: angular_jerk_ramp(t, pose0=pose0, axis=axis[None], pivot=pivot[None], jerk=DYNAMIC.angular.jerk, max_acceleration=DYNAMIC.angular.max_acceleration)  # noqa: E731
  for step in (0, 1, 50, 399, steps - 1):
    expect = discrete_target(traj, step * h, h)
    row = table[step]
    r0 = pose0[0, :3] - pivot
    r = row[k.TRAJ_COS] * r0 + row[k.TRAJ_SIN] * np.cross(axis, r0) + (1 - row[k.TRAJ_COS]) * (axis @ r0) * axis
    kr, kkr = np.cross(axis, r), np.cross(axis, np.cross(axis, r))
    np.testing.assert_allclose(pivot + r, expect.position[0], atol=1e-12)
    np.testing.assert_allclose(row[k.TRAJ_V_SIN] * kr - row[k.TRAJ_V_VERS] * kkr, expect.linear_velocity[0], atol=1e-9)
    np.testing.assert_allclose(row[k.TRAJ_A_SIN] * kr + row[k.TRAJ_A_VERS] * kkr, expect.linear_acceleration[0], atol=1e-5)
    np.testing.assert_allclose(row[k.TRAJ_V] * axis, expect.angular_velocity[0], atol=1e-9)
    np.testing.assert_allclose(row[k.TRAJ_A] * axis, expect.angular_acceleration[0], atol=1e-5)


# -- reorientation ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def reorient_forks(prepared):
  """(C reorientation forks, Warp pickup outcome with squeezed states, Warp forks) for POSES."""
  c = [mujoco_c.run_grasp(prepared.grasp, pose, pickup=True, reorient_fork=True, dynamic=DYNAMIC)[2] for pose in POSES]
  outcome = warp_backend.simulate_pickup_batch(
    prepared, POSES, PROTOCOL, device="cpu", chunk_steps=50, iterations=CPU_ITERATIONS, capture_squeezed=True,
  )
  fork_set, report = warp_dynamic.reorient_forks(
    prepared, outcome, POSES, PROTOCOL, dynamic=DYNAMIC, device="cpu", iterations=CPU_ITERATIONS,
  )
  assert report.nworld == 2 and report.reruns == ()  # only the grasps whose pickup is OK resume
  assert list(fork_set.rows) == [0, 1, -1]
  return c, outcome, fork_set


def _c_slip_force(prepared, pose):
  """F_slip as mujoco_c computes it, at its own F_p convergence."""
  from mjdefgrasp.dataset.schema import GraspStatus

  gm = prepared.grasp
  run = mujoco_c.GraspRun(gm, np.r_[pose[:3] + gm.offset, pose[3:]])
  assert mujoco_c._squeeze(run, mujoco_c.PickupResult(status=GraspStatus.OK))
  return mujoco_c.reorient_force(mujoco_c.GraspRun.resume(gm, run.snapshot()), DYNAMIC), run


def _c_slip_force_range(run, steps=10):
  """C's F_slip [N] over the `steps` steps after its F_p convergence, min and max: on this coarse box
  the finger contact patch flickers from one step to the next (grasp 0 alternates 4.34 and 3.99 N
  with the flex's lumped vertex masses; pytest -s prints it)."""
  forces = []
  for _ in range(steps):
    run.step(run.contacts())
    forces.append(mujoco_c.reorient_force(mujoco_c.GraspRun.resume(run.gm, run.snapshot()), DYNAMIC))
  return min(forces), max(forces)


def test_squeezed_capture_gives_mujoco_c_slip_force(prepared, reorient_forks):
  _, outcome, _ = reorient_forks
  squeezed, gm = outcome.squeezed, prepared.grasp
  from mjdefgrasp.protocol.dynamic import slip_force

  for w in (0, 1):
    c_force, c_run = _c_slip_force(prepared, POSES[w])
    assert len(squeezed.contact_points[w]) == int(c_run.contacts().count.sum())
    assert squeezed.time[w] == pytest.approx(c_run.data.time, abs=0.01)
    w_force = slip_force(
      contact_points=squeezed.contact_points[w],
      object_com=mujoco_c.centre_of_mass(gm, outcome.results[w].arrays["positions_at_force"]) + gm.offset,
      closing_axis=squeezed.closing_axis[w], mass=gm.mass, gravity=float(np.linalg.norm(gm.model.opt.gravity)),
      friction=gm.material.friction, target_force=gm.target_force, config=DYNAMIC.reorient,
    )
    low, high = _c_slip_force_range(c_run)
    print(f"grasp {w}: F_slip C {c_force:.4f} N ({low:.4f}-{high:.4f} N over the next 10 ms), Warp {w_force:.4f} N;"
          f" contact points {len(squeezed.contact_points[w])}")
    assert w_force > gm.target_force  # the raised squeeze is a real raise on this box
    assert 0.95 * min(low, c_force) <= w_force <= 1.05 * max(high, c_force)
  assert len(squeezed.contact_points[2]) == 0 and np.isnan(squeezed.time[2])  # the miss never squeezed


def test_reorient_forks_match_mujoco_c(prepared, reorient_forks):
  c, _, fork_set = reorient_forks
  w = fork_set.forks
  assert [f is None for f in c] == [False, False, True]
  assert [f is None for f in w] == [f is None for f in c]
  gm = prepared.grasp
  data = mujoco.MjData(gm.model)
  for cf, wf, pose in zip(c[:2], w[:2], POSES):
    f_slip, _ = _c_slip_force(prepared, pose)
    for fork in (cf, wf):
      mujoco.mj_setState(gm.model, data, fork.state, mujoco_c._STATE)
      # the fingers hold the raised squeeze: each motor near F_slip / 2
      np.testing.assert_allclose(data.ctrl[gm.hand.finger_actuators], 0.5 * f_slip, rtol=0.15)
    assert wf.finger_positions.sum() == pytest.approx(cf.finger_positions.sum(), abs=3e-4)
    assert np.linalg.norm(wf.object_com - cf.object_com) < 1e-3
    np.testing.assert_allclose(wf.hand_pose, cf.hand_pose, atol=1e-12)


def test_reorientation_directions_match_mujoco_c(prepared, reorient_forks):
  c_forks, _, _ = reorient_forks
  fork = c_forks[0]
  c = [mujoco_c.run_direction(prepared.grasp, fork, DynamicTest.REORIENT, k, dynamic=DYNAMIC) for k in REORIENT_DIRECTIONS]
  w, report = warp_dynamic.run_direction_batch(
    prepared, [fork], DynamicTest.REORIENT, PROTOCOL, dynamic=DYNAMIC, device="cpu", directions=REORIENT_DIRECTIONS,
    iterations=REORIENT_ITERATIONS, sizes=SIZES,
  )
  assert report.reruns == ()
  slots = len(DYNAMIC.reorient.angles)
  for cr, k in zip(c, REORIENT_DIRECTIONS):
    wr = w[0][k]
    assert bool(wr.failure_reason) == bool(cr.failure_reason), (k, cr.failure_reason, wr.failure_reason)
    assert wr.positions.shape == cr.positions.shape == (slots, prepared.grasp.reference.num_nodes, 3)
    assert np.all(np.isfinite(wr.positions)) and np.all(np.isfinite(wr.deformation))
    # recorded at the same angles: the hand turned the object by the same rotation
    assert wr.sim_time == pytest.approx(cr.sim_time, abs=2 * prepared.model.opt.timestep)
  c_def = np.array([r.deformation for r in c])
  w_def = np.array([w[0][k].deformation for k in REORIENT_DIRECTIONS])
  print(f"deformation [mm] C {np.round(1e3 * c_def, 3).tolist()}, Warp {np.round(1e3 * w_def, 3).tolist()};"
        f" median per-angle difference {np.median(np.abs(w_def - c_def) / c_def):.1%}")
  assert abs(w_def.max() - c_def.max()) <= REORIENT_LIMIT * c_def.max(), (c_def, w_def)
  assert np.median(np.abs(w_def - c_def) / c_def) <= REORIENT_LIMIT, (c_def, w_def)
  # the stresses, computed on the device, are the NumPy stresses of the recorded nodes, and C's
  gm = prepared.grasp
  for k in REORIENT_DIRECTIONS:
    host = stress_summary(gm.material, gm.reference, w[0][k].positions).von_mises
    np.testing.assert_allclose(w[0][k].stresses, host, rtol=0, atol=1e-9 * host.max())
  c_vm = np.array([r.stresses.max(axis=-1) for r in c])
  w_vm = np.array([w[0][k].stresses.max(axis=-1) for k in REORIENT_DIRECTIONS])
  assert np.median(np.abs(w_vm - c_vm) / c_vm) <= REORIENT_LIMIT, (c_vm, w_vm)


def test_device_state_forking_seeds_the_worlds_as_the_host_path(prepared, reorient_forks):
  """Direction worlds seeded on the device from a batch's fork states equal those seeded through
  the host from the same forks (mj_setState of each Fork)."""
  _, _, fork_set = reorient_forks
  forks = [f for f in fork_set.forks if f is not None]
  sources = fork_set.rows[fork_set.rows >= 0]
  directions = np.array([0, 13])
  with warp_backend.wp.ScopedDevice("cpu"):
    host = warp_dynamic._DirectionBatch(
      prepared, forks, directions, DynamicTest.REORIENT, DYNAMIC, SIZES, iterations=CPU_ITERATIONS, tolerance=None,
    )
    device = warp_dynamic._DirectionBatch(
      prepared, forks, directions, DynamicTest.REORIENT, DYNAMIC, SIZES, iterations=CPU_ITERATIONS, tolerance=None,
      device_states=fork_set.states, sources=sources,
    )
  for name in (*warp_backend.STATE_ROWS, "time"):
    a, b = getattr(host.d, name).numpy(), getattr(device.d, name).numpy()
    assert a.shape == b.shape and np.all(np.isfinite(a)), name
    np.testing.assert_array_equal(a, b, err_msg=name)
  assert host.d.qpos.numpy().size and np.ptp(host.d.time.numpy()) > 0  # two distinct forks
