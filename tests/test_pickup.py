"""Pickup on MuJoCo C: a centred grasp holds at every paper modulus; failures are classified."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest

from mjdefgrasp import InputError, Material
from mjdefgrasp.api import evaluate
from mjdefgrasp.dataset.schema import FEATURE_COLUMNS, TABLE_COLUMNS
from mjdefgrasp.grasps.pose import GraspSet
from mjdefgrasp.material import PAPER_MODULI
from mjdefgrasp.cli.main import main
from mjdefgrasp.protocol.config import ForceRule, PickupConfig, PickupSuccessRule, ProtocolConfig, SqueezeConfig
from mjdefgrasp.protocol.dynamic import REFERENCE_ANGULAR, REFERENCE_LINEAR, DynamicConfig
from mjdefgrasp.scene.build import SceneConfig

# Top-down grasp across the prism's 3 cm side (world y), pads centred 5 mm above its middle:
# hand z (approach) = −world z, hand x (closing) = world y.
TOP_DOWN = np.array([0.0, 0.70710678, 0.70710678, 0.0])
CENTRED = np.r_[0.0, 0.0, 0.106, TOP_DOWN]
BESIDE = np.r_[0.0, 0.10 + 0.015 + 0.04, 0.106, TOP_DOWN]  # 10 cm beside the object's side face


@pytest.fixture(scope="module")
def centred_runs(tmp_path_factory):
  return evaluate(
    "prism",
    young=PAPER_MODULI,
    grasps=GraspSet(poses=CENTRED[None]),
    tests="pickup",
    out=tmp_path_factory.mktemp("centred"),
    jobs=2,
    progress=False,
  )


def test_centred_grasp_picks_up_and_holds_at_every_modulus(centred_runs):
  table = centred_runs
  assert list(table.young) == list(PAPER_MODULI)
  assert (table.status == "ok").all(), table[["young", "status", "failure_reason"]]
  assert (table.pickup_success == 1.0).all()
  # held for the whole 5 s with the object sinking less than 2 mm on the pads
  assert (table.pickup_slip < 2e-3).all(), table[["young", "pickup_slip"]]
  assert (table.sim_time > PickupConfig().hold_time).all()


def test_metrics_follow_stiffness(centred_runs):
  table = centred_runs.set_index("young")
  for column in ("stress_max", "deformation_max", "strain_energy", *FEATURE_COLUMNS):
    assert table[column].notna().all(), column
  # the same force deforms a softer object more and stores more energy in it
  assert table.deformation_max.is_monotonic_decreasing
  assert table.strain_energy.is_monotonic_decreasing
  assert table.loc[2e9, "deformation_max"] < 1e-5
  assert table.loc[2e4, "deformation_max"] > 1e-4
  np.testing.assert_allclose(table.grav_align, np.pi / 2, atol=1e-3)
  # the pads close on the prism's 3 cm side (plus the flex's collision radius on each side),
  # further on a softer object
  assert table.gripper_sep.between(0.025, 0.03 + 2 * SceneConfig().flex_radius + 1e-5).all()
  assert table.gripper_sep.is_monotonic_increasing
  assert table.squeeze_dist.is_monotonic_decreasing
  # dynamic tests did not run: missing, never 0
  assert table[["linear_instability", "angular_instability", "deformation_controllability"]].isna().all().all()


def test_results_directory(tmp_path):
  table = evaluate(
    "prism", grasps=GraspSet(poses=np.stack([CENTRED, BESIDE])), out=tmp_path, jobs=1, progress=False, tests="pickup",
    protocol=ProtocolConfig(pickup=PickupConfig(hold_time=0.2)),
  )
  assert list(table.columns) == list(TABLE_COLUMNS)
  disk = pd.read_parquet(tmp_path / "results.parquet")
  pd.testing.assert_frame_equal(disk, table)
  import h5py

  with h5py.File(tmp_path / "arrays" / "prism_E2e5.h5") as f:
    n = f["positions_at_force"].shape[1]
    assert f["poses"].shape == (2, 7)
    assert f["pre_contact_positions"].shape == (2, n, 3)
    assert f["stresses_under_gravity"].shape[0] == 2
    assert f["pure_distances"].shape == (2, 2)
    assert f.attrs["young"] == 2e5
  assert (tmp_path / "run.json").exists()


def test_grasp_beside_the_object_is_no_contact(tmp_path):
  table = evaluate(
    "prism", grasps=GraspSet(poses=BESIDE[None]), out=tmp_path, jobs=1, progress=False, tests="pickup",
    protocol=ProtocolConfig(pickup=PickupConfig(hold_time=0.2)),
  )
  row = table.iloc[0]
  assert row.status == "no_contact" and row.failure_reason == "a finger closed without touching the object"
  assert np.isnan(row.pickup_success) and np.isnan(row.stress_max) and np.isnan(row.pure_dist)
  # the same grasp given less time to close than it takes: the reason is the timeout
  late = evaluate(
    "prism", grasps=GraspSet(poses=BESIDE[None]), out=tmp_path / "late", jobs=1, progress=False, tests="pickup",
    protocol=ProtocolConfig(squeeze=SqueezeConfig(close_timeout=0.05), pickup=PickupConfig(hold_time=0.2)),
  ).iloc[0]
  assert late.status == "no_contact" and late.failure_reason == "the fingers did not both touch the object within 0.05 s"
  assert late.sim_time == pytest.approx(0.05, abs=2e-3)


def test_reference_protocol_on_the_command_line_is_the_reference_codes_whole_battery(tmp_path):
  # --protocol reference switches the acceleration ramps with the squeeze and pickup rules (the
  # reference's pickup ends 50 steps off the platform, so this run is short)
  grasp_file = tmp_path / "centred.npy"
  np.save(grasp_file, CENTRED[None])
  out = tmp_path / "out"
  argv = ["eval", "prism", "--grasp-file", str(grasp_file), "--tests", "pickup", "--out", str(out), "--quiet"]
  assert main([*argv, "--protocol", "reference"]) == 0
  run = json.loads((out / "run.json").read_text())
  assert run["config"]["dynamic"] == json.loads(json.dumps(dataclasses.asdict(DynamicConfig.reference())))
  assert run["config"]["dynamic"]["linear"]["jerk"] == REFERENCE_LINEAR.jerk != DynamicConfig().linear.jerk
  assert run["config"]["dynamic"]["angular"]["max_acceleration"] == REFERENCE_ANGULAR.max_acceleration
  assert run["config"]["protocol"]["squeeze"]["force_rule"] == ForceRule.REFERENCE.value
  assert run["config"]["protocol"]["pickup"]["success_rule"] == PickupSuccessRule.REFERENCE_STEPS.value
  assert pd.read_parquet(out / "results.parquet").status.tolist() == ["ok"]


def test_warp_settings_on_mujoco_c_get_a_notice(tmp_path, capsys):
  # the notice comes before the object is loaded: a grasp file that misses ends the run cheaply
  grasp_file = tmp_path / "beside.npy"
  np.save(grasp_file, BESIDE[None])
  argv = ["eval", "prism", "--grasp-file", str(grasp_file), "--tests", "pickup", "--out", str(tmp_path / "out"), "--quiet"]
  assert main([*argv, "--warp-tolerance", "1e-4", "--warp-solver", "newton"]) == 2
  err = capsys.readouterr().err.strip().splitlines()
  assert err[0] == "notice: the Warp solver settings (tolerance, solver) are not used: this run is on MuJoCo C", err
  assert len(err) == 2 and "no part of prism between the fingers" in err[1], err


def test_same_seed_same_results(tmp_path):
  kwargs = dict(grasps=2, seed=7, jobs=1, progress=False, tests="pickup", protocol=ProtocolConfig(pickup=PickupConfig(hold_time=0.2)))
  a = evaluate("prism", out=tmp_path / "a", **kwargs)
  b = evaluate("prism", out=tmp_path / "b", **kwargs)
  columns = [c for c in TABLE_COLUMNS if c != "wall_time"]
  pd.testing.assert_frame_equal(a[columns], b[columns])
  c = evaluate("prism", out=tmp_path / "c", **{**kwargs, "seed": 8})
  assert not np.allclose(a[["px", "py", "pz"]].to_numpy(), c[["px", "py", "pz"]].to_numpy())


def test_interrupted_run_resumes_without_redoing_finished_grasps(tmp_path):
  kwargs = dict(grasps=GraspSet(poses=np.stack([BESIDE, BESIDE + [0.01, 0, 0, 0, 0, 0, 0]])), jobs=1, progress=False, tests="pickup",
                protocol=ProtocolConfig(pickup=PickupConfig(hold_time=0.2)))
  evaluate("prism", out=tmp_path, **kwargs)
  stamp = {p: p.stat().st_mtime_ns for p in (tmp_path / "partial").rglob("grasp_*.npz")}
  (tmp_path / "partial" / "prism_E2e5" / "grasp_00001.npz").unlink()  # as if killed before grasp 1 finished
  table = evaluate("prism", out=tmp_path, **kwargs)
  assert len(table) == 2
  kept = tmp_path / "partial" / "prism_E2e5" / "grasp_00000.npz"
  assert kept.stat().st_mtime_ns == stamp[kept]
  with pytest.raises(InputError, match="different configuration"):
    evaluate("prism", out=tmp_path, **{**kwargs, "young": 2e6})


def test_bad_material_is_rejected_before_simulating(tmp_path):
  with pytest.raises(InputError, match="Young"):
    evaluate("prism", young=(2e5, -1.0), out=tmp_path, progress=False)
  with pytest.raises(InputError, match="Poisson"):
    evaluate("prism", material=Material(poisson=0.6), out=tmp_path)
