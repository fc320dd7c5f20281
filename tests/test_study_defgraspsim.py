"""DefGraspSim-layout export and import on synthetic units (names, shapes, round trip, derivation)."""

from __future__ import annotations

import h5py
import numpy as np
import pandas as pd
import pytest

from mjdefgrasp import InputError
from mjdefgrasp.cli import study_commands
from mjdefgrasp.dataset import defgraspsim, schema
from mjdefgrasp.metrics.deformation import max_deformation

N, NODES, ELEMENTS, D = 3, 11, 17, 16
TESTS = ("pickup", "reorient", "linear", "angular")


def _unit(rng, *, young=2e5):
  """A unit as evaluate would give it: table rows and reference arrays consistent with them."""
  pre = rng.normal(size=(N, NODES, 3)) * 0.01
  under_gravity = pre + rng.normal(size=pre.shape) * 1e-4
  stresses = rng.uniform(1e2, 1e4, size=(N, ELEMENTS))
  se = rng.uniform(1e-4, 1e-3, size=N)
  success = np.array([1.0, 0.0, 1.0])
  dists = {k: rng.uniform(0.0, 0.02, size=(N, 2)) for k in ("pure_distances", "perp_distances", "edge_distances")}
  contacts = rng.integers(1, 9, size=(N, 2)).astype(float)
  lin = rng.uniform(0, 50, size=(N, D))
  ang = rng.uniform(0, 1000, size=(N, D))
  meshes = pre[:, None, None] + rng.normal(size=(N, D, 4, NODES, 3)) * 1e-4
  arrays = {
    "pickup_success": success,
    "pre_contact_se": se * 0.1, "se_at_force": se * 0.9, "se_under_gravity": se,
    "gripper_distance_at_force": rng.uniform(0.02, 0.03, N), "gripper_force_at_force": rng.uniform(1, 2, N),
    "pre_contact_stresses": stresses * 0.1, "stresses_at_force": stresses * 0.9, "stresses_under_gravity": stresses,
    "pre_contact_positions": pre, "positions_at_force": pre + 1e-5, "positions_under_gravity": under_gravity,
    **dists, "num_gripper_contacts": contacts,
    "gripper_positions_under_gravity": rng.uniform(0.01, 0.02, size=(N, 2)),
    "directions": np.broadcast_to(rng.normal(size=(D, 3)), (N, D, 3)).copy(),
    "lin_acc_fail_accs": lin, "ang_acc_fail_accs": ang, "timed_out": np.zeros((N, D)),
    "reorientation_meshes": meshes, "reorientation_stresses": rng.uniform(size=(N, D, 4, ELEMENTS)),
  }
  ok = success == 1
  table = pd.DataFrame({
    "object": "sphere_flat", "material": "corotational", "young": young, "poisson": 0.3, "density": 1000.0,
    "friction": 0.7, "grasp_id": [0, 2, 5],
    **{c: rng.normal(size=N) for c in schema.POSE_COLUMNS},
    "status": np.where(ok, "ok", "dropped"), "failure_reason": np.where(ok, "", "a finger lost all contact during pickup"),
    "pickup_success": success,
    "stress_max": np.where(ok, stresses.max(axis=1), np.nan),
    "deformation_max": np.where(ok, max_deformation(pre, under_gravity), np.nan),
    "strain_energy": np.where(ok, se, np.nan),
    "linear_instability": lin.mean(axis=1), "angular_instability": ang.mean(axis=1),
    "deformation_controllability": max_deformation(pre[:, None, None], meshes).reshape(N, -1).max(axis=1),
    "pure_dist": dists["pure_distances"].mean(axis=1), "perp_dist": dists["perp_distances"].mean(axis=1),
    "num_contacts": contacts.mean(axis=1), "edge_dist": dists["edge_distances"].mean(axis=1),
    "squeeze_dist": rng.uniform(size=N), "gripper_sep": rng.uniform(size=N), "grav_align": rng.uniform(size=N),
    "target_force": 1.0, "mass": 0.1, "pickup_slip": 1e-4, "squeeze_time": 0.4, "sim_time": 6.0, "wall_time": 10.0,
    "solver_warnings": 0,
  })
  return defgraspsim.normalize_table(table), arrays


@pytest.fixture
def exported(tmp_path):
  rng = np.random.default_rng(3)
  units = [_unit(rng, young=e) for e in (2e5, 2e9)]
  files = []
  for table, arrays in units:
    files += defgraspsim.write_unit(tmp_path / "results", table, arrays, tests=TESTS)
  table = defgraspsim.normalize_table(pd.concat([t for t, _ in units]))
  return tmp_path / "results", files, table, units


def test_reference_file_names():
  assert defgraspsim.number_text(2e5) == "2e5" and defgraspsim.number_text(2e9) == "2e9"
  assert defgraspsim.number_text(2.5e4) == "2.5e4" and defgraspsim.number_text(1000.0) == "1000"
  assert defgraspsim.number_text(0.3) == "0.3"
  path = defgraspsim.result_path("results", object_name="sphere_flat", density=1000, young=2e5, poisson=0.3, mode="lin_acc")
  assert path.as_posix() == "results/sphere_flat/2e5/sphere_flat_1000_2e5_0.3_lin_acc_tag_results.h5"


def test_export_has_the_reference_names_and_shapes(exported):
  root, files, _, units = exported
  assert len(files) == 8  # 2 moduli × 4 tests
  symbols = {"N": N, "n": NODES, "T": ELEMENTS, "D": D}
  for path in files:
    with h5py.File(path, "r") as f:
      mode = f.attrs["mode"]
      assert path.name.endswith(f"_{mode}_tag_results.h5")
      assert f["grasp_index"].shape == (N,)
      for name, shape in schema.ARRAY_SHAPES.items():
        assert f[name].shape == tuple(symbols.get(s, s) for s in shape), (path.name, name)
      # what this mode did not measure is NaN, never 0
      for other, names in defgraspsim.MODE_ONLY.items():
        for name in names:
          assert np.isnan(f[name][()]).all() != (other == mode), (path.name, name)
  table, arrays = units[0]
  with h5py.File(root / "sphere_flat" / "2e5" / "sphere_flat_1000_2e5_0.3_reorient_tag_results.h5", "r") as f:
    np.testing.assert_array_equal(f["reorientation_meshes"][()], arrays["reorientation_meshes"])
    np.testing.assert_array_equal(f["pre_contact_positions"][()], arrays["pre_contact_positions"])
    np.testing.assert_array_equal(f["grasp_index"][()], table.grasp_id)
    assert f.attrs["young"] == 2e5


def test_import_of_our_export_gives_back_the_table(exported, tmp_path):
  root, _, table, _ = exported
  pd.testing.assert_frame_equal(defgraspsim.import_results(root), table)
  out = tmp_path / "imported.parquet"
  assert study_commands.main(["import-defgraspsim", str(root), "--out", str(out)]) == 0
  pd.testing.assert_frame_equal(pd.read_parquet(out), table)


def test_import_of_reference_files_derives_the_metrics(exported):
  root, files, table, _ = exported
  for path in files:  # a genuine reference file: no table of ours, unrun rows all zero
    with h5py.File(path, "a") as f:
      del f[defgraspsim.TABLE_GROUP]
  imported = defgraspsim.import_results(root, friction=0.7)
  derivable = [
    "object", "young", "poisson", "density", "friction", "grasp_id", "pickup_success", "stress_max", "deformation_max",
    "strain_energy", "linear_instability", "angular_instability", "deformation_controllability",
    "pure_dist", "perp_dist", "edge_dist", "num_contacts", "status",
  ]
  pd.testing.assert_frame_equal(imported[derivable], table[derivable], rtol=1e-9)
  assert imported[["target_force", *schema.POSE_COLUMNS]].isna().all().all()  # unknowable: missing, not made up


def test_grasps_a_reference_run_never_reached_are_left_out(exported):
  root, files, table, _ = exported
  for path in files:
    with h5py.File(path, "a") as f:
      del f[defgraspsim.TABLE_GROUP]
      for name in schema.ARRAY_SHAPES:
        data = f[name][()]
        data[1] = 0.0  # the reference's "never ran"
        f[name][...] = data
  imported = defgraspsim.import_results(root)
  assert len(imported) == 2 * (N - 1)
  assert 2 not in set(imported.grasp_id)


def test_export_refuses_inconsistent_input(tmp_path):
  table, arrays = _unit(np.random.default_rng(0))
  with pytest.raises(InputError, match="grasps"):
    defgraspsim.write_unit(tmp_path, table.iloc[:2], arrays, tests=("pickup",))
  with pytest.raises(InputError, match="no DefGraspSim mode"):
    defgraspsim.write_unit(tmp_path, table, arrays, tests=("shake",))
  bad = dict(arrays, directions=np.zeros((N, 8, 3)))
  with pytest.raises(InputError, match="reference layout needs"):
    defgraspsim.write_unit(tmp_path, table, bad, tests=("linear",))


def _as_reference(files, edit=None):
  """Turns our export into genuine reference files (no table of ours), then edits each (path, f)."""
  for path in files:
    with h5py.File(path, "a") as f:
      del f[defgraspsim.TABLE_GROUP]
      if edit is not None:
        edit(path, f)


@pytest.mark.parametrize("case", ["dataset missing", "dataset of another shape", "never run"])
def test_import_of_files_not_in_the_reference_layout_is_named(exported, case):
  root, files, _, _ = exported

  def edit(path, f):
    if case == "dataset missing" and "lin_acc" in path.name:
      del f["lin_acc_fail_accs"]
    elif case == "dataset of another shape" and "reorient" in path.name:
      del f["reorientation_meshes"]
      f["reorientation_meshes"] = np.zeros((N, 5))
    elif case == "never run":
      for name in schema.ARRAY_SHAPES:
        if name in f:
          f[name][...] = 0.0

  _as_reference(files, edit)
  message = {"dataset missing": "no dataset 'lin_acc_fail_accs', which a DefGraspSim lin_acc file has",
             "dataset of another shape": "datasets of another shape than a DefGraspSim reorient file's",
             "never run": "the result files hold no finished grasp"}[case]
  with pytest.raises(InputError, match=message):
    defgraspsim.import_results(root)


def test_import_command_refuses_a_bad_friction_or_output_name(exported, tmp_path):
  root, _, _, _ = exported
  for argv, message in (([str(root), "--friction", "-1"], "--friction must be a finite number >= 0"),
                        ([str(root), "--friction", "inf"], "--friction must be a finite number >= 0"),
                        ([str(root), "--out", str(tmp_path / "table.csv")], "name it \\*.parquet")):
    parser = __import__("argparse").ArgumentParser()
    study_commands.add_import_arguments(parser)
    with pytest.raises(InputError, match=message):
      study_commands.run_import(parser.parse_args(argv))
  assert not (tmp_path / "table.csv").exists()


def test_import_refuses_a_file_name_that_gives_no_material(exported):
  root, files, _, _ = exported
  _as_reference(files)
  path = files[0]
  path.rename(path.with_name(path.name.replace("_2e5_", "_nan_").replace("_2e9_", "_nan_")))
  with pytest.raises(InputError, match="the file name gives E = nan Pa"):
    defgraspsim.import_results(root)
