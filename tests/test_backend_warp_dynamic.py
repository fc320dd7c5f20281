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

import numpy as np
import pytest

from mjdefgrasp.material import Material
from mjdefgrasp.protocol.dynamic import DynamicConfig, DynamicTest
from mjdefgrasp.scene.build import build_scene

pytest.importorskip("warp")
pytest.importorskip("mujoco_warp")

from mjdefgrasp.backends import mujoco_c  # noqa: E402
from mjdefgrasp.backends import warp as warp_backend  # noqa: E402
from mjdefgrasp.backends import warp_dynamic  # noqa: E402
from test_backend_warp import CPU_ITERATIONS, POSES, PROTOCOL, box_object  # noqa: E402

DYNAMIC = DynamicConfig(fork_delay=0.03)  # the short protocol holds 0.05 s
DIRECTIONS = [0, 4, 8, 13]  # one per ring, both hemispheres
PER_DIRECTION_LIMIT = 0.40
MEAN_LIMIT = 0.15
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


def _both(prepared, fork, test):
  c = [mujoco_c.run_direction(prepared.grasp, fork, test, k, dynamic=DYNAMIC) for k in DIRECTIONS]
  w, report = warp_dynamic.run_direction_batch(
    prepared, [fork], test, PROTOCOL, dynamic=DYNAMIC, device="cpu", directions=DIRECTIONS,
    iterations=CPU_ITERATIONS, sizes=SIZES,
  )
  assert report.nworld == len(DIRECTIONS) and report.reruns == ()
  return c, [w[0][k] for k in DIRECTIONS]


def test_linear_failure_acceleration_matches_mujoco_c(prepared, fork):
  c, w = _both(prepared, fork, DynamicTest.LINEAR)
  for cr, wr in zip(c, w):
    assert not wr.failure_reason
    assert wr.timed_out == cr.timed_out
    if cr.timed_out:
      assert wr.failure_acceleration == DYNAMIC.linear.max_acceleration
    else:
      assert abs(wr.failure_acceleration - cr.failure_acceleration) <= PER_DIRECTION_LIMIT * cr.failure_acceleration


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
