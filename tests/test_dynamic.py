"""Dynamic tests on MuJoCo C: directions, state forking, physical trends, NaN after a drop."""

from __future__ import annotations

import numpy as np
import pytest

from mjdefgrasp import Material
from mjdefgrasp.api import evaluate
from mjdefgrasp.backends import mujoco_c
from mjdefgrasp.grasps.pose import GraspSet
from mjdefgrasp.mesh.source import load_object
from mjdefgrasp.protocol.config import PickupConfig, ProtocolConfig, SqueezeConfig
from mjdefgrasp.protocol.directions import DIRECTIONS
from mjdefgrasp.protocol.dynamic import REFERENCE_LINEAR, DynamicConfig, DynamicTest, ReorientConfig, slip_force
from mjdefgrasp.scene.build import build_scene

TOP_DOWN = np.array([0.0, 0.70710678, 0.70710678, 0.0])
CENTRED = np.r_[0.0, 0.0, 0.106, TOP_DOWN]
END = np.r_[0.035, 0.0, 0.106, TOP_DOWN]  # pad centres 1.5 cm from the prism's end (it is 10 cm long)
SHORT = ProtocolConfig(pickup=PickupConfig(hold_time=0.2))


def test_directions_as_documented():
  assert DIRECTIONS.shape == (16, 3)
  np.testing.assert_allclose(np.linalg.norm(DIRECTIONS, axis=1), 1.0)
  polar = np.degrees(np.arccos(DIRECTIONS[:, 2]))
  np.testing.assert_allclose(polar, [30] * 4 + [90] * 8 + [150] * 4, atol=1e-9)
  azimuth = np.degrees(np.arctan2(DIRECTIONS[:, 1], DIRECTIONS[:, 0])) % 360
  np.testing.assert_allclose(azimuth[:4], [0, 90, 180, 270], atol=1e-9)
  np.testing.assert_allclose(azimuth[4:12], np.arange(0, 360, 45), atol=1e-9)
  for v in DIRECTIONS:  # every antipode present
    assert np.min(np.linalg.norm(DIRECTIONS + v, axis=1)) < 1e-12


def test_slip_force_two_point_model():
  config = ReorientConfig()
  axis = np.array([0.0, 1.0, 0.0])
  # patch 2 cm long along x centred on the COM's projection: R = 1 cm, r = 2 cm
  points = np.array([[-0.01, 0.015, 0.0], [0.01, 0.015, 0.0], [-0.01, -0.015, 0.0], [0.01, -0.015, 0.0]])
  mass, g, mu, f_p = 0.1, 9.81, 0.7, 1.0
  f = slip_force(contact_points=points, object_com=np.zeros(3), closing_axis=axis, mass=mass, gravity=g,
                 friction=mu, target_force=f_p, config=config)
  f2 = 0.01 * mass * g / 0.02
  assert f == pytest.approx(1.3 * (mass * g + 2 * f2) / mu)
  # degenerate patch (one point) is guarded: the cap, never NaN
  f = slip_force(contact_points=points[:1], object_com=np.zeros(3), closing_axis=axis, mass=mass, gravity=g,
                 friction=mu, target_force=f_p, config=config)
  assert f == pytest.approx(10 * f_p)
  # capped at 10 F_p, floored at F_p
  far = slip_force(contact_points=points * 0.01, object_com=np.array([0.05, 0, 0]), closing_axis=axis, mass=mass,
                   gravity=g, friction=mu, target_force=f_p, config=config)
  assert far == pytest.approx(10 * f_p)


@pytest.fixture(scope="module")
def prism_model():
  return mujoco_c.prepare(build_scene(load_object("prism"), Material(young=2e5)), SHORT)


def test_forked_run_is_bit_identical_to_resimulating(prism_model):
  _, fork_a, _ = mujoco_c.run_grasp(prism_model, CENTRED, pickup=False, acceleration_fork=True)
  _, fork_b, _ = mujoco_c.run_grasp(prism_model, CENTRED, pickup=False, acceleration_fork=True)
  np.testing.assert_array_equal(fork_a.state, fork_b.state)
  for test, k in ((DynamicTest.LINEAR, 4), (DynamicTest.ANGULAR, 6)):
    first = mujoco_c.run_direction(prism_model, fork_a, test, k)
    again = mujoco_c.run_direction(prism_model, fork_a, test, k)  # the same fork, reused
    fresh = mujoco_c.run_direction(prism_model, fork_b, test, k)  # a re-simulated squeeze
    assert first.failure_acceleration == again.failure_acceleration == fresh.failure_acceleration
    assert first.sim_time == fresh.sim_time
  # the model is left as it was (gravity back on, platform colliding again)
  assert prism_model.model.opt.gravity[2] == pytest.approx(-9.81)
  assert prism_model.model.geom_contype[prism_model.platform_geom] != 0


def test_end_grasp_fails_at_lower_linear_acceleration(tmp_path):
  # At the paper's F_p (1.3 m g / μ) an end grasp cannot even lift the prism (it tilts onto the
  # platform: the torsional friction of the pads balances the weight only ~1 cm off the centre),
  # so both grasps squeeze at 4 m g / μ; the reference code's jerk (100 m/s³) gives slip the time
  # to carry the object off the pads before the 50 m/s² cap.
  strong = ProtocolConfig(squeeze=SqueezeConfig(safety_factor=4.0), pickup=PickupConfig(hold_time=0.2))
  table = evaluate("prism", grasps=GraspSet(poses=np.stack([CENTRED, END])), tests="linear", out=tmp_path,
                   jobs=2, progress=False, protocol=strong, dynamic=DynamicConfig(linear=REFERENCE_LINEAR))
  assert (table.status == "ok").all(), table[["status", "failure_reason"]]
  centred, end = table.linear_instability
  assert 0 < end < centred <= 50.0


def _controllability(young: float, directions=(0, 5, 9, 14)) -> float:
  gm = mujoco_c.prepare(build_scene(load_object("prism"), Material(young=young)), SHORT)
  result, _, fork = mujoco_c.run_grasp(gm, CENTRED, pickup=False, reorient_fork=True)
  assert fork is not None, result.status
  runs = [mujoco_c.run_direction(gm, fork, DynamicTest.REORIENT, k) for k in directions]
  assert all(np.isfinite(r.deformation).all() for r in runs)
  return max(float(r.deformation.max()) for r in runs)


def test_deformation_controllability_follows_stiffness():
  # four of the 16 directions (one per polar ring and the two horizontal axes) keep this test short
  stiff = _controllability(2e9)
  soft = _controllability(2e4)
  assert stiff < 5e-4
  assert soft > stiff


def test_dropped_grasp_has_nan_dynamic_metrics(tmp_path):
  weak = ProtocolConfig(squeeze=SqueezeConfig(safety_factor=0.3), pickup=PickupConfig(hold_time=0.5))
  table = evaluate("prism", grasps=GraspSet(poses=CENTRED[None]), out=tmp_path, jobs=1, progress=False,
                   protocol=weak, dynamic=DynamicConfig())
  row = table.iloc[0]
  assert row.status == "dropped"
  assert row.pickup_success == 0.0
  for column in ("linear_instability", "angular_instability", "deformation_controllability"):
    assert np.isnan(row[column]), column
