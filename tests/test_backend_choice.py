"""--backend / --device resolution and the Warp path through evaluate (Warp's CPU device)."""

from __future__ import annotations

import numpy as np
import pytest

from mjdefgrasp import InputError
from mjdefgrasp.api import Test, evaluate, resolve_backend
from mjdefgrasp.backends import warp as warp_backend
from mjdefgrasp.cli.main import main
from mjdefgrasp.grasps.pose import GraspSet
from mjdefgrasp.mesh import io
from mjdefgrasp.protocol.config import PickupConfig, ProtocolConfig
from mjdefgrasp.scene.build import SceneConfig


def test_backend_resolution():
  assert resolve_backend("mujoco", (Test.PICKUP,)) == "mujoco"
  assert resolve_backend("warp", (Test.PICKUP,)) == "warp"
  expected = "warp" if warp_backend.cuda_available() else "mujoco"
  assert resolve_backend("auto", (Test.PICKUP,)) == expected
  assert resolve_backend("auto", tuple(Test)) == expected
  assert resolve_backend("warp", tuple(Test)) == "warp"  # the whole battery runs on Warp
  with pytest.raises(InputError, match="unknown backend"):
    resolve_backend("bullet", (Test.PICKUP,))


def test_cuda_device_without_gpu_is_a_clear_error(capsys, tmp_path):
  if warp_backend.cuda_available():
    pytest.skip("this machine has a CUDA device")
  code = main(["eval", "prism", "--backend", "warp", "--device", "cuda", "--tests", "pickup", "--grasps", "1", "--quiet",
               "--out", str(tmp_path / "results")])
  err = capsys.readouterr().err.strip().splitlines()
  assert code == 2 and len(err) == 1


def _box_and_grasps(folder):
  """The 36-node test box as a .msh file, and two grasps: centred top-down (pads 15 mm below the
  top) and the same 15 cm to the side (no contact)."""
  from test_backend_warp import box_object

  box = box_object(folder)
  path = folder / "box.msh"
  io.save_tetmesh(box.tet, path)
  top = box.tet.nodes[:, 2].max()
  pose = np.r_[0.0, 0.0, top + 0.101 - 0.015, 0.0, 0.70710678, 0.70710678, 0.0]
  beside = pose + np.r_[0.0, 0.15, 0, 0, 0, 0, 0]
  return path, GraspSet(poses=np.stack([pose, beside]))


def test_warp_backend_through_evaluate_matches_mujoco_c(tmp_path):
  # The Warp backend's own parity tests cover the physics; this checks the evaluate() wiring on the
  # same 36-node box, with the solver capped at 50 iterations so Warp's CPU device stays quick.
  path, grasps = _box_and_grasps(tmp_path)
  kwargs = dict(grasps=grasps, tests="pickup", jobs=1, progress=False,
                scene_config=SceneConfig(iterations=50),
                protocol=ProtocolConfig(pickup=PickupConfig(hold_time=0.1, platform_drop=0.01)))
  c = evaluate(path, out=tmp_path / "c", backend="mujoco", **kwargs)
  w = evaluate(path, out=tmp_path / "w", backend="warp", device="cpu", **kwargs)
  assert list(c.status) == list(w.status)
  assert list(c.status) == ["ok", "no_contact"]
  assert c.pickup_success[0] == w.pickup_success[0]
  for column in ("gripper_sep", "pure_dist"):
    assert w[column][0] == pytest.approx(c[column][0], rel=0.1), column


def test_warp_battery_through_evaluate_matches_mujoco_c(tmp_path, capsys):
  """All four tests on Warp through evaluate(): the same rows, columns and arrays as MuJoCo C.

  16 directions per dynamic test; one reorientation angle at twice the speed keeps Warp's CPU
  device to a few minutes; the per-test physics parity is in test_backend_warp_dynamic.py. Both
  backends run the same 50-iteration solver cap. Measured (C, Warp; the test prints them):
  linear_instability 46.5, 46.4 m/s²; angular_instability 635.0, 635.6 rad/s²;
  deformation_controllability 0.270, 0.273 mm.
  """
  import h5py

  from mjdefgrasp.protocol.dynamic import DynamicConfig, ReorientConfig

  path, grasps = _box_and_grasps(tmp_path)
  dynamic = DynamicConfig(
    fork_delay=0.03,
    reorient=ReorientConfig(angular_speed=6.0, angles=(np.pi / 4,)),
  )
  kwargs = dict(grasps=grasps, jobs=1, dynamic=dynamic,
                scene_config=SceneConfig(iterations=50),
                protocol=ProtocolConfig(pickup=PickupConfig(hold_time=0.1, platform_drop=0.01)))
  c = evaluate(path, out=tmp_path / "c", backend="mujoco", progress=False, **kwargs)
  capsys.readouterr()
  w = evaluate(path, out=tmp_path / "w", backend="warp", device="cpu", progress=True, **kwargs)
  shown = capsys.readouterr().err
  for batch in ("squeeze + pickup", "reorientation forks", "linear directions", "angular directions", "reorient directions"):
    assert batch in shown, batch  # each batch shows its bar of finished worlds
  assert "2/2" in shown and "16/16" in shown  # pickup: 2 grasps; directions: the OK grasp x 16
  assert list(c.status) == list(w.status) == ["ok", "no_contact"]
  assert c.pickup_success[0] == w.pickup_success[0] == 1.0
  for column in ("linear_instability", "angular_instability", "deformation_controllability", "stress_max"):
    assert np.isfinite(c[column][0]) and np.isfinite(w[column][0]), column
    assert np.isnan(c[column][1]) and np.isnan(w[column][1]), column
  with capsys.disabled():  # the figures quoted in the docstring (pytest -s shows them)
    for column in ("linear_instability", "angular_instability", "deformation_controllability"):
      print(f"\n{column}: C {c[column][0]:.6g}, Warp {w[column][0]:.6g}", end="")
  for column in ("linear_instability", "angular_instability"):
    assert w[column][0] == pytest.approx(c[column][0], rel=0.15), column
  assert w.deformation_controllability[0] == pytest.approx(c.deformation_controllability[0], rel=0.3)
  with h5py.File(next((tmp_path / "c").rglob("*.h5"))) as fc, h5py.File(next((tmp_path / "w").rglob("*.h5"))) as fw:
    assert sorted(fc) == sorted(fw)


def test_auto_keeps_stiff_units_on_mujoco_c(monkeypatch):
  from mjdefgrasp.api import unit_backends
  from mjdefgrasp.material import ElasticModel, Material

  moduli = [Material(young=e) for e in (2e4, 2e5, 2e6, 2e9)]
  monkeypatch.setattr(warp_backend, "cuda_available", lambda: True)
  assert list(unit_backends("auto", tuple(Test), moduli, SceneConfig())) == ["warp", "warp", "warp", "mujoco"]
  assert list(unit_backends("warp", tuple(Test), moduli, SceneConfig())) == ["warp"] * 4  # asked for: kept on the GPU
  assert list(unit_backends("auto", tuple(Test), moduli, SceneConfig(newton_min_young=1e6))) == ["warp", "warp", "mujoco", "mujoco"]
  assert list(unit_backends("auto", tuple(Test), [Material(model=ElasticModel.RIGID)], SceneConfig())) == ["mujoco"]
  monkeypatch.setattr(warp_backend, "cuda_available", lambda: False)
  assert list(unit_backends("auto", tuple(Test), moduli, SceneConfig())) == ["mujoco"] * 4


def test_auto_run_with_a_stiff_modulus_splits_between_backends(tmp_path, monkeypatch, capsys):
  # A CUDA device is pretended and Warp runs on its CPU device: the 2e5 Pa unit goes to Warp, the
  # 2e9 Pa one to MuJoCo C, whose rows must be exactly a MuJoCo C run's.
  import json

  path, grasps = _box_and_grasps(tmp_path)
  kwargs = dict(grasps=grasps, tests="pickup", jobs=1, progress=False,
                scene_config=SceneConfig(iterations=50),
                protocol=ProtocolConfig(pickup=PickupConfig(hold_time=0.1, platform_drop=0.01)))
  monkeypatch.setattr(warp_backend, "cuda_available", lambda: True)
  mixed = evaluate(path, out=tmp_path / "auto", backend="auto", device="cpu", young=(2e5, 2e9), **kwargs)
  assert "E = 2e+09 Pa run on MuJoCo C" in capsys.readouterr().err
  units = json.loads((tmp_path / "auto" / "run.json").read_text())["units"]
  assert {u["young"]: u["backend"] for u in units.values()} == {2e5: "warp", 2e9: "mujoco"}
  c = evaluate(path, out=tmp_path / "c", backend="mujoco", young=2e9, **kwargs)
  stiff = mixed[mixed.young == 2e9].reset_index(drop=True)
  assert list(stiff.status) == list(c.status) == ["ok", "no_contact"]
  for column in ("pickup_success", "gripper_sep", "pure_dist", "stress_max"):
    np.testing.assert_array_equal(stiff[column].to_numpy(), c[column].to_numpy(), err_msg=column)
  soft = mixed[mixed.young == 2e5]
  assert list(soft.status) == ["ok", "no_contact"] and soft.pickup_success.iloc[0] == 1.0
