"""Study configuration, planning and the checks that run before any simulation (no physics)."""

from __future__ import annotations

import collections
import dataclasses
import pathlib
import re

import pytest

from mjdefgrasp import InputError
from mjdefgrasp.cli import study_commands
from mjdefgrasp.dataset import study
from mjdefgrasp.mesh.primitives import PRIMITIVES
from mjdefgrasp.protocol.config import ForceRule, ProtocolConfig
from mjdefgrasp.protocol.dynamic import REFERENCE_ANGULAR, REFERENCE_LINEAR, DynamicConfig

SMALL = """
objects = ["prism", "spheroid"]
moduli = [2e5, 2e6]
grasps = 2
tests = ["pickup"]
out = "results"

[material]
friction = 0.5

[protocol]
pickup.hold_time = 0.2
squeeze.force_rule = "reference"

[dynamic]
fork_delay = 0.1
"""


def _write(tmp_path: pathlib.Path, text: str = SMALL) -> pathlib.Path:
  path = tmp_path / "study.toml"
  path.write_text(text)
  return path


def test_toml_study_with_protocol_overrides(tmp_path):
  config = study.load_config(_write(tmp_path))
  assert [o.name for o in config.objects] == ["prism", "spheroid"]
  assert config.moduli == (2e5, 2e6)
  assert config.material.friction == 0.5 and config.material.poisson == 0.3
  assert config.protocol.pickup.hold_time == 0.2
  assert config.protocol.pickup.platform_speed == ProtocolConfig().pickup.platform_speed
  assert config.protocol.squeeze.force_rule is ForceRule.REFERENCE
  assert config.dynamic.fork_delay == 0.1
  assert config.out == tmp_path.resolve() / "results"  # relative to the study file
  assert [u.name for u in study.units(config)] == ["prism_E2e5", "prism_E2e6", "spheroid_E2e5", "spheroid_E2e6"]


def test_reference_preset_is_the_reference_codes_whole_battery(tmp_path):
  # the preset switches the acceleration ramps too (linear jerk 100 m/s³, angular cap 1250 rad/s²);
  # a [dynamic] table still overrides on top of it
  config = study.load_config(_write(tmp_path, SMALL.replace("[protocol]\n", '[protocol]\npreset = "reference"\n')))
  assert config.protocol.squeeze.force_rule is ForceRule.REFERENCE
  assert config.dynamic == dataclasses.replace(DynamicConfig.reference(), fork_delay=0.1)
  assert config.dynamic.linear == REFERENCE_LINEAR and config.dynamic.angular == REFERENCE_ANGULAR
  assert config.dynamic.linear != DynamicConfig().linear and config.dynamic.angular != DynamicConfig().angular
  assert study.load_config(_write(tmp_path)).dynamic == dataclasses.replace(DynamicConfig(), fork_delay=0.1)


def test_command_line_overrides(tmp_path):
  config = study.load_config(_write(tmp_path), overrides=["grasps=5", "protocol.pickup.hold_time=0.5", "moduli=[2e4]"])
  assert config.grasps == 5 and config.protocol.pickup.hold_time == 0.5 and config.moduli == (2e4,)


def test_warp_shared_moduli_reaches_evaluate_only_when_set(tmp_path):
  assert "warp_shared_moduli" not in study.load_config(_write(tmp_path)).warp.evaluate_options()
  on_warp = study.load_config(_write(tmp_path), overrides=["backend='warp'"])
  config = study.load_config(_write(tmp_path), overrides=["backend='warp'", "warp.shared_moduli=false"])
  assert config.warp.evaluate_options() == {"warp_shared_moduli": False}
  # given, it is part of a Warp study's hash (its units' results depend on it); left out, old hashes stand
  assert study.config_hash(config) != study.config_hash(on_warp)


@pytest.mark.parametrize(
  "override, message",
  [
    ("colour=1", "unknown key 'colour'"),
    ("protocol.pickup.hold_tme=1", "unknown setting protocol.pickup.hold_tme"),
    ("protocol.pickup.hold_time='long'", "protocol.pickup.hold_time cannot be"),
    ("protocol.squeeze.force_rule='magic'", "protocol.squeeze.force_rule must be one of"),
    ("material.young=1e5", "not material.young"),
    ("backend='cuda'", "unknown backend 'cuda'"),
    ("gpus='x'", "gpus must be a whole number, got 'x'"),
    ("units_per_gpu=1.5", "units_per_gpu must be a whole number, got 1.5"),
    ("jobs=true", "jobs must be a whole number, got True"),
    ("units_per_gpu=0", "units_per_gpu must be at least 1, got 0"),
    ("warp.tolerance=0", "warp.tolerance must be a finite number > 0 or 'scene', got 0.0"),
    ("warp.tolerance=inf", "warp.tolerance cannot be inf"),
    ("warp.iterations=0", "warp.iterations must be a whole number >= 1 or 'scene', got 0"),
    ("warp.iterations=1.5", "warp.iterations cannot be 1.5"),
    ("warp.solver='pgs'", "warp.solver must be one of ['cg', 'newton'], got 'pgs'"),
    ("warp.tol=1e-4", "unknown setting warp.tol; known: tolerance, iterations, solver, shared_moduli"),
    ("warp.shared_moduli=1", "warp.shared_moduli cannot be 1"),
    ("warp=3", "warp is a table of settings"),
    # tables and lists of the wrong type, values out of range: named, never a traceback
    ("material='jelly'", "material is a table of the material's settings"),
    ("protocol=3", "protocol is a table of protocol settings"),
    ("dynamic=5", "dynamic is a table of dynamic-test settings"),
    ("tests=5", "tests is a list of test names"),
    ("tests=[5]", "tests is a list of test names"),
    ("material.poisson='abc'", "material: "),
    ("material.colour=1", "unknown material key 'colour'"),
    ("objects=[{source='prism', scale='abc'}]", "an object's scale is a number"),
    ("seed=-1", "seed must be a whole number >= 0, got -1"),
    ("protocol.pickup.hold_time=-1.0", "protocol.pickup.hold_time must be a finite number >= 0, got -1.0"),
    ("protocol.squeeze.close_timeout=inf", "protocol.squeeze.close_timeout cannot be inf"),
    ("protocol.squeeze.close_timeout=0.0", "protocol.squeeze.close_timeout must be a finite number > 0, got 0.0"),
    ("protocol.settle.max_turn=0.0", "protocol.settle.max_turn must be a number > 0 (inf: no limit), got 0.0"),
    ("protocol.divergence.max_spread=1.0", "protocol.divergence.max_spread must be a number > 1 (a multiple of the rest size"),
    ("dynamic.linear.jerk=0.0", "dynamic.linear.jerk must be a finite number > 0, got 0.0"),
    ("dynamic.reorient.angles=[1.0, 0.5]", "dynamic.reorient.angles must be increasing finite angles > 0"),
  ],
)
def test_bad_settings_are_named(tmp_path, override, message):
  with pytest.raises(InputError, match=re.escape(message)):
    study.load_config(_write(tmp_path), overrides=[override])


def test_bad_lists(tmp_path):
  with pytest.raises(InputError, match="unknown test 'shake'"):
    study.load_config(_write(tmp_path), overrides=['tests=["shake"]'])
  with pytest.raises(InputError, match="listed twice"):
    study.load_config(_write(tmp_path), overrides=["moduli=[2e5, 2e5]"])
  with pytest.raises(InputError, match="share the name"):
    study.load_config(_write(tmp_path), overrides=['objects=["prism", "prism"]'])
  with pytest.raises(InputError, match="Young's modulus must be > 0"):
    study.load_config(_write(tmp_path), overrides=["moduli=[-1.0]"])


@pytest.mark.parametrize("content", ["folder", b"\x89PNG\r\n\x1a\n\x00\xff\xfe"], ids=["folder", "binary"])
def test_study_file_that_is_not_text_is_named(tmp_path, content):
  path = tmp_path / "study.toml"
  if content == "folder":
    path.mkdir()
  else:
    path.write_bytes(content)
  with pytest.raises(InputError, match="is a folder|not a text"):
    study.load_config(path)


def test_paper_preset():
  config = study.load_config(preset="paper")
  assert tuple(o.name for o in config.objects) == tuple(PRIMITIVES)
  assert config.moduli == (2e4, 2e5, 2e6, 2e9)
  assert config.grasps == 50
  assert config.tests == ("pickup", "reorient", "linear", "angular")
  assert config.protocol == ProtocolConfig()
  assert len(study.units(config)) == 36
  with pytest.raises(InputError, match="unknown preset"):
    study.load_config(preset="nope")


def test_config_hash_ignores_the_unit_lists_but_not_the_physics(tmp_path):
  config = study.load_config(_write(tmp_path))
  extended = dataclasses.replace(config, moduli=(2e5, 2e6, 2e9), jobs=7, out=tmp_path / "elsewhere")
  assert study.config_hash(extended) == study.config_hash(config)
  slower = dataclasses.replace(config, protocol=ProtocolConfig())
  assert study.config_hash(slower) != study.config_hash(config)


def test_warp_study_hash_holds_the_backend_collider_setting(tmp_path, monkeypatch):
  pytest.importorskip("mujoco_warp")
  from mjdefgrasp.backends import warp as warp_backend

  config = dataclasses.replace(study.load_config(_write(tmp_path)), backend=study.Backend.WARP)
  before = study.config_hash(config)
  monkeypatch.setattr(warp_backend, "WARP_CCD_TOLERANCE", 2 * warp_backend.WARP_CCD_TOLERANCE)
  assert study.config_hash(config) != before
  # the MuJoCo C backend's hash does not depend on Warp's settings (earlier studies still resume)
  c_config = dataclasses.replace(config, backend=study.Backend.MUJOCO)
  c_hash = study.config_hash(c_config)
  monkeypatch.setattr(warp_backend, "WARP_CCD_TOLERANCE", 4 * warp_backend.WARP_CCD_TOLERANCE)
  assert study.config_hash(c_config) == c_hash


def test_warp_table_reaches_each_unit_and_the_hash(tmp_path, monkeypatch):
  pytest.importorskip("mujoco_warp")
  base = study.load_config(_write(tmp_path), overrides=["backend=warp"])
  config = study.load_config(_write(tmp_path, SMALL.replace("[material]", "[warp]\ntolerance = 1e-4\niterations = 100\n\n[material]")),
                             overrides=["backend=warp"])
  assert config.warp == study.WarpSolverSettings(tolerance=1e-4, iterations=100)
  assert study.config_hash(config) != study.config_hash(base)
  assert study.config_hash(dataclasses.replace(config, warp=study.WarpSolverSettings())) == study.config_hash(base)
  # MuJoCo C ignores the table, so it leaves a C study's hash alone
  c_hash = study.config_hash(dataclasses.replace(base, backend=study.Backend.MUJOCO))
  assert study.config_hash(dataclasses.replace(config, backend=study.Backend.MUJOCO)) == c_hash

  for backend, expected in [(study.Backend.WARP, {"warp_tolerance": 1e-4, "warp_iterations": 100}), (study.Backend.MUJOCO, {})]:
    seen = _evaluate_kwargs(dataclasses.replace(config, backend=backend), tmp_path, monkeypatch)
    assert {key: value for key, value in seen.items() if key.startswith("warp_")} == expected


def test_warp_scene_setting_reaches_evaluate_and_the_hash(tmp_path, monkeypatch):
  # "scene" asks for the scene's solve where evaluate's soft default (tolerance 1e-4, cap 50) would apply
  pytest.importorskip("mujoco_warp")
  base = study.load_config(_write(tmp_path), overrides=["backend=warp"])
  scene = study.load_config(_write(tmp_path), overrides=["backend=warp", "warp.tolerance='scene'", "warp.iterations='scene'"])
  assert scene.warp == study.WarpSolverSettings(tolerance="scene", iterations="scene")
  assert study.config_hash(scene) != study.config_hash(base)
  seen = _evaluate_kwargs(scene, tmp_path, monkeypatch)
  assert (seen["warp_tolerance"], seen["warp_iterations"]) == ("scene", "scene")
  with pytest.raises(InputError, match="warp.tolerance must be a finite number > 0 or 'scene'"):
    study.load_config(_write(tmp_path), overrides=["backend=warp", "warp.tolerance='fast'"])


def _evaluate_kwargs(config: study.StudyConfig, tmp_path: pathlib.Path, monkeypatch) -> dict:
  """The keyword arguments of the `evaluate` call that the study's first unit runs."""
  from mjdefgrasp import api

  seen = {}

  def evaluate_stub(source, *, out, **kwargs):
    seen.update(kwargs)
    raise RuntimeError("stop after the call")

  monkeypatch.setattr(api, "evaluate", evaluate_stub)
  task = study._task(config, study.StudyLayout(tmp_path / "root"), study.units(config)[:1], jobs=1, progress=False)
  with pytest.raises(RuntimeError, match="stop after the call"):
    study.run_call(task)
  return seen


def test_timestep_reaches_each_unit_and_the_hash(tmp_path, monkeypatch):
  base = study.load_config(_write(tmp_path))
  config = study.load_config(_write(tmp_path, "timestep = 0.002\n" + SMALL))
  assert config.timestep == 0.002
  assert study.config_hash(config) != study.config_hash(base)
  assert study.config_hash(dataclasses.replace(config, timestep=None)) == study.config_hash(base)
  for bad, message in [("timestep = 0.0", "timestep must be a finite step > 0 s"), ("timestep = 'fast'", "timestep must be a step")]:
    with pytest.raises(InputError, match=message):
      study.load_config(_write(tmp_path, bad + "\n" + SMALL))

  for timestep, expected in [(0.002, (0.002, 0.002)), (None, None)]:
    scene = _evaluate_kwargs(dataclasses.replace(config, timestep=timestep), tmp_path, monkeypatch).get("scene_config")
    assert (None if scene is None else (scene.timestep, scene.contact_solref[0])) == pytest.approx(expected)


@pytest.mark.parametrize("units, grasps, cores", [(36, 50, 16), (4, 1, 2), (4, 2, 2), (3, 1, 16), (1, 1, 1), (10, 3, 64)])
def test_parallelism_never_oversubscribes(units, grasps, cores):
  at_once, jobs = study.parallelism(units, grasps, cores)
  assert 1 <= at_once <= units
  assert at_once * jobs <= max(cores, 1)
  # cores stay busy: either every unit runs at once, or the running units' grasps cover the cores
  assert at_once == units or at_once * jobs >= cores - grasps or at_once * grasps >= cores - grasps


def test_parallelism_policy():
  assert study.parallelism(36, 50, 16) == (1, 16)  # the paper: one unit at a time, all cores on its grasps
  assert study.parallelism(4, 1, 2) == (2, 1)  # one grasp per unit: two units at once


def _no_simulation(monkeypatch):
  calls = collections.Counter()

  def forbidden(task):
    calls["run_call"] += 1
    raise AssertionError("a unit ran")

  monkeypatch.setattr(study, "run_call", forbidden)
  return calls


def test_dry_run_lists_units_and_cost_and_writes_nothing(tmp_path, monkeypatch, capsys):
  calls = _no_simulation(monkeypatch)
  config = study.load_config(_write(tmp_path))
  report = study.run(config, dry_run=True)
  text = capsys.readouterr().err
  assert "4 units" in text and "estimate:" in text and "core-seconds" in text
  for name in ("prism_E2e5", "prism_E2e6", "spheroid_E2e5", "spheroid_E2e6"):
    assert name in text
  assert report.ran == () and not calls
  assert not config.out.exists()


def test_cost_estimate_scales_with_grasps_and_mesh(tmp_path):
  config = study.load_config(_write(tmp_path))
  layout = study.StudyLayout(config.out)
  sizes = {"prism": (382, 1460), "spheroid": (822, 2739)}
  pending = study.units(config)
  cost = study.estimate_cost(config, layout, pending, sizes)
  more = study.estimate_cost(dataclasses.replace(config, grasps=4), layout, pending, sizes)
  assert more.core_seconds == pytest.approx(2 * cost.core_seconds)
  assert cost.per_unit["spheroid_E2e5"] / cost.per_unit["prism_E2e5"] == pytest.approx(2739 / 1460)
  pickup = config.protocol.pickup
  expected = 2 * (study.SQUEEZE_SIM_SECONDS + pickup.lowering_time + pickup.hold_time) * study.DEFAULT_WALL_PER_SIM_SECOND_PER_ELEMENT * 1460
  assert cost.per_unit["prism_E2e5"] == pytest.approx(expected)


def test_unwritable_output_fails_before_any_simulation(tmp_path, monkeypatch):
  calls = _no_simulation(monkeypatch)
  blocker = tmp_path / "a-file"
  blocker.write_text("not a directory")
  config = dataclasses.replace(study.load_config(_write(tmp_path)), out=blocker / "study")
  with pytest.raises(InputError, match="output directory is not writable"):
    study.run(config)
  assert not calls


def test_disk_full_fails_before_any_simulation(tmp_path, monkeypatch):
  calls = _no_simulation(monkeypatch)
  config = study.load_config(_write(tmp_path))
  usage = collections.namedtuple("usage", "total used free")
  monkeypatch.setattr(study.shutil, "disk_usage", lambda path: usage(10**9, 10**9 - 10**6, 10**6))
  with pytest.raises(InputError, match=r"needs about .* GB and only 0\.00 GB are free"):
    study.run(config)
  assert not calls


def test_cli_reports_errors_in_one_line(tmp_path, capsys):
  assert study_commands.main(["study", str(tmp_path / "missing.toml")]) == 2
  err = capsys.readouterr().err.strip()
  assert err.startswith("mjdefgrasp: error:") and "no such study file" in err and "\n" not in err
  assert study_commands.main(["import-defgraspsim", str(tmp_path)]) == 2
  assert "no DefGraspSim result files" in capsys.readouterr().err


def test_a_different_configuration_in_the_same_root_is_refused(tmp_path, monkeypatch):
  _no_simulation(monkeypatch)
  config = study.load_config(_write(tmp_path))
  config.out.mkdir()
  study._write_study_file(study.StudyLayout(config.out), config, study.config_hash(config))
  changed = dataclasses.replace(config, protocol=ProtocolConfig())
  with pytest.raises(InputError, match="different configuration"):
    study.run(changed)
