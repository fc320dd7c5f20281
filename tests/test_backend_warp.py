"""Warp backend (Warp's CPU device) against MuJoCo C: same grasps, same outcomes, one batch.

A 36-node box and a shortened protocol keep this cheap; the solver iteration cap is lowered on
the Warp model only (on the CPU MuJoCo Warp runs every M+K iteration, converged or not). The
Warp batch runs with the scene's solver (CG) and with Newton.
"""

from __future__ import annotations

import numpy as np
import pytest

from mjdefgrasp.dataset.schema import GraspStatus
from mjdefgrasp.material import Material
from mjdefgrasp.mesh import io
from mjdefgrasp.mesh.source import load_object
from mjdefgrasp.protocol.config import PickupConfig, ProtocolConfig, SqueezeConfig
from mjdefgrasp.scene.build import build_scene
from mjdefgrasp.tetra.tetmesh import structured_box

wp = pytest.importorskip("warp")
pytest.importorskip("mujoco_warp")

from mjdefgrasp.backends import mujoco_c  # noqa: E402
from mjdefgrasp.backends import warp as warp_backend  # noqa: E402

TOP_DOWN = np.array([0.0, 0.70710678, 0.70710678, 0.0])  # approach −z, closing along world y
POSES = np.array([
  np.r_[0.0, 0.0, 0.086, TOP_DOWN],  # centred across the 3 cm side
  np.r_[0.01, 0.0, 0.091, TOP_DOWN],  # off centre and higher
  np.r_[0.0, 0.155, 0.086, TOP_DOWN],  # beside the object: no contact
])
PROTOCOL = ProtocolConfig(
  squeeze=SqueezeConfig(closing_speed=0.2, force_ramp_time=0.1),
  pickup=PickupConfig(hold_time=0.05, platform_drop=0.01),
)
CPU_ITERATIONS = 50
CONTINUOUS = ("stress_max", "deformation_max", "strain_energy", "squeeze_time", "gripper_distance_at_force",
              "gripper_force_at_force")
FEATURES = ("pure_dist", "perp_dist", "num_contacts", "edge_dist", "squeeze_dist", "gripper_sep", "grav_align")
MEDIAN_RELATIVE_LIMIT = 0.10


def box_object(folder, extents=(0.06, 0.03, 0.04), counts=(4, 3, 3)):
  """A structured tetrahedral box (Kuhn: 6 tets per cell), loaded through the normal path."""
  path = folder / "box.msh"
  io.save_tetmesh(structured_box(extents, counts), path)
  return load_object(path)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
  return build_scene(box_object(tmp_path_factory.mktemp("box")), Material(young=2e5))


@pytest.fixture(scope="module")
def c_results(scene):
  gm = mujoco_c.prepare(scene, PROTOCOL)
  return [mujoco_c.run_pickup(gm, pose) for pose in POSES]


@pytest.fixture(scope="module")
def prepared(scene):
  return warp_backend.prepare(scene, PROTOCOL)


# Both constraint solvers minimize the same convex problem each step, so each must meet the same
# parity with MuJoCo C (which runs the scene's CG).
@pytest.fixture(scope="module", params=[None, warp_backend.SolverMethod.NEWTON], ids=["scene_solver", "newton"])
def warp_outcome(prepared, request):
  return warp_backend.simulate_pickup_batch(
    prepared, POSES, PROTOCOL, device="cpu", chunk_steps=50, iterations=CPU_ITERATIONS, solver=request.param
  )


def _relative(a: float, b: float) -> float:
  return abs(a - b) / max(abs(a), abs(b), 1e-12)


def test_whole_battery_is_one_batch(warp_outcome, request):
  report = warp_outcome.report
  assert report.solver is (request.node.callspec.params["warp_outcome"] or warp_backend.SolverMethod.CG)
  assert report.nworld == len(POSES) and len(warp_outcome.results) == len(POSES)
  assert report.reruns == ()  # the derived buffer sizes suffice
  assert report.saturated_steps.shape == (len(POSES),)


def test_solver_tally_is_consistent(warp_outcome):
  # Each step's batch count is its slowest world's, so it bounds every world's sum; a step at the
  # cap adds the cap's iterations; nothing exceeds the cap on every step. The running worlds'
  # count sits between: a world's sum covers only its running steps, and finished worlds only add.
  report = warp_outcome.report
  assert report.solver_iterations.shape == (len(POSES),) and np.all(report.solver_iterations > 0)
  assert report.batch_solver_iterations >= report.running_batch_solver_iterations >= report.solver_iterations.max()
  assert report.batch_solver_iterations <= CPU_ITERATIONS * report.steps
  assert np.all(report.solver_iterations >= CPU_ITERATIONS * report.saturated_steps)
  assert 0 < report.mean_solver_iterations <= CPU_ITERATIONS


def test_same_statuses_as_mujoco_c(c_results, warp_outcome):
  assert [r.status for r in c_results] == [GraspStatus.OK, GraspStatus.OK, GraspStatus.NO_CONTACT]
  assert [r.status for r in warp_outcome.results] == [r.status for r in c_results]
  c_success = np.array([r.pickup_success for r in c_results])
  w_success = np.array([r.pickup_success for r in warp_outcome.results])
  np.testing.assert_array_equal(np.isnan(c_success), np.isnan(w_success))
  agree = (c_success == w_success) | (np.isnan(c_success) & np.isnan(w_success))
  assert agree.mean() >= 0.95


def test_metrics_and_features_agree_with_mujoco_c(c_results, warp_outcome):
  differences = []
  for c, w in zip(c_results, warp_outcome.results):
    if c.status is not GraspStatus.OK:
      assert not w.features and np.isnan(w.stress_max)
      continue
    for name in CONTINUOUS:
      differences.append(_relative(getattr(c, name), getattr(w, name)))
    for name in FEATURES:
      differences.append(_relative(c.features[name], w.features[name]))
    assert np.isfinite(w.pickup_slip)
    assert set(w.arrays) == set(c.arrays)
    for key, value in c.arrays.items():
      assert np.shape(w.arrays[key]) == np.shape(value), key
  assert np.median(differences) < MEDIAN_RELATIVE_LIMIT, differences
  # the deformed shape itself, not only its summary: node positions at F_p within 0.2 mm
  for c, w in zip(c_results[:2], warp_outcome.results[:2]):
    assert np.abs(c.arrays["positions_at_force"] - w.arrays["positions_at_force"]).max() < 2e-4


def test_cuda_request_without_a_gpu_is_an_input_error():
  if warp_backend.cuda_available():
    pytest.skip("this machine has a CUDA device")
  from mjdefgrasp.errors import InputError

  with pytest.raises(InputError, match="CUDA"):
    warp_backend.resolve_device("cuda")


def test_battery_reports_each_batch_as_it_ends(prepared):
  # A benchmark under a time limit prints batches as they end; the callback must see the very
  # report objects the battery returns, in the order they ran.
  from mjdefgrasp.backends import warp_dynamic

  seen = []
  results, runs, reports = warp_dynamic.run_battery_batch(
    prepared, POSES[:1], PROTOCOL, tests={"pickup"}, device="cpu", iterations=CPU_ITERATIONS,
    on_batch=lambda name, report: seen.append((name, report)),
  )
  assert [name for name, _ in seen] == list(reports) == ["pickup"]
  assert all(report is reports[name] for name, report in seen)
  assert seen[0][1].nworld == 1 and seen[0][1].steps > 0 and seen[0][1].wall_time > 0
  assert results[0].status is GraspStatus.OK and runs == {}
