"""`evaluate(warp_tolerance=..., warp_iterations=..., warp_solver=...)` reach every Warp batch and keep
their runs apart from the scene's."""

import pytest

pytest.importorskip("mujoco_warp")

from mjdefgrasp import api  # noqa: E402
from mjdefgrasp.api import evaluate  # noqa: E402
from mjdefgrasp.backends import warp_dynamic  # noqa: E402


class _Stop(Exception):
  pass


SETTINGS = ("tolerance", "iterations", "solver")


@pytest.fixture
def seen(monkeypatch):
  """The options evaluate handed its latest Warp battery (and, under "calls", every battery's, in
  order); the battery stops the run (_Stop) as it starts stepping."""
  options_seen = {"calls": []}

  def battery(prepared, poses, protocol, **options):
    options_seen.update(options, nworld=len(poses))
    options_seen["calls"].append(options)

    def stop():
      raise _Stop
      yield

    return stop()

  monkeypatch.setattr(warp_dynamic, "battery_steps", battery)
  return options_seen


def _soft_default(name: str):
  return getattr(api.SOFT_WARP_SOLVE, name)


@pytest.mark.parametrize("setting, value", [("tolerance", 1e-5), ("iterations", 100), ("solver", "newton")])
def test_warp_solver_setting_reaches_the_battery_batch(seen, tmp_path, setting, value):
  others = [name for name in SETTINGS if name != setting]
  hashes = []
  for given, expected in ((None, _soft_default(setting)), (value, value), ("scene", None)):
    out = tmp_path / f"run_{given}"
    with pytest.raises(_Stop):
      evaluate("prism", grasps=2, tests="pickup", backend="warp", device="cpu", **{f"warp_{setting}": given}, out=out,
               progress=False)
    assert seen[setting] == expected and seen["nworld"] == 2
    assert all(seen[name] == _soft_default(name) for name in others)  # a soft unit: the others take the soft default
    hashes.append((out / "config.hash").read_text())
  # a resumed run never mixes grasps simulated at another solver tolerance or iteration cap; the
  # soft default's solver is the scene's, so there None and "scene" are one run
  default, given, scene = hashes
  assert given not in (default, scene) and (default == scene) == (setting == "solver")


def test_stiff_units_keep_the_scene_solve_where_none_is_given(seen, tmp_path):
  # the soft default's cap of 50 would also bound a stiff unit's M+K solve (runaways at 2e9 Pa)
  with pytest.raises(_Stop):
    evaluate("prism", young=(2e5, 2e9), grasps=2, tests="pickup", backend="warp", device="cpu", out=tmp_path,
             progress=False)
  soft, stiff = seen["calls"]
  assert [soft[name] for name in SETTINGS] == [_soft_default(name) for name in SETTINGS] == [1e-4, 50, None]
  assert [stiff[name] for name in SETTINGS] == [None, None, None]


def test_scene_runs_hash_as_runs_from_before_the_soft_default(seen, tmp_path, monkeypatch):
  # every run without options was simulated at the scene's solve before SOFT_WARP_SOLVE: a run
  # that asks for the scene's solve resumes such a run, one that takes the soft default does not
  def run_hash(name: str, **options) -> str:
    with pytest.raises(_Stop):
      evaluate("prism", grasps=2, tests="pickup", backend="warp", device="cpu", out=tmp_path / name, progress=False,
               **options)
    return (tmp_path / name / "config.hash").read_text()

  default = run_hash("default")
  scene = run_hash("scene", warp_tolerance="scene", warp_iterations="scene")
  monkeypatch.setattr(api, "SOFT_WARP_SOLVE", api.WarpSolve())  # as evaluate was before it
  before = run_hash("before")
  assert seen["calls"][-1]["tolerance"] is None and seen["calls"][-1]["iterations"] is None
  assert scene == before != default


def test_unknown_warp_solver_is_an_input_error(tmp_path):
  from mjdefgrasp.backends import warp as warp_backend
  from mjdefgrasp.errors import InputError

  with pytest.raises(InputError, match="--warp-solver must be one of") as error:
    evaluate("prism", grasps=2, tests="pickup", backend="warp", device="cpu", warp_solver="pgs", out=tmp_path, progress=False)
  # the message names the backend's solvers
  assert str([method.value for method in warp_backend.SolverMethod]) in str(error.value)


def test_backend_collider_setting_is_part_of_a_warp_run_hash(seen, monkeypatch, tmp_path):
  # results simulated under another float32 collider tolerance are never resumed into a run
  from mjdefgrasp.backends import warp as warp_backend

  hashes = []
  for tolerance in (warp_backend.WARP_CCD_TOLERANCE, 2 * warp_backend.WARP_CCD_TOLERANCE):
    monkeypatch.setattr(warp_backend, "WARP_CCD_TOLERANCE", tolerance)
    out = tmp_path / f"run_{tolerance:g}"
    with pytest.raises(_Stop):
      evaluate("prism", grasps=2, tests="pickup", backend="warp", device="cpu", out=out, progress=False)
    hashes.append((out / "config.hash").read_text())
  assert hashes[0] != hashes[1]


@pytest.mark.parametrize("young, settings, warned", [
  (2e9, {"warp_iterations": 50}, True),
  (2e9, {"warp_solver": "cg"}, True),
  (2e9, {"warp_tolerance": 1e-4}, False),  # the cap and solver stay the scene's
  (2e5, {"warp_iterations": 50, "warp_solver": "cg"}, False),  # CG at cap 50 is the measured faster setting there
])
def test_a_stiff_object_under_a_short_warp_solve_is_noticed(seen, tmp_path, capsys, young, settings, warned):
  # at 2e9 Pa the cap also bounds the M+K solve (the GPU's prism grasps ran away at cap 50 with CG),
  # and CG held MuJoCo C's pickups for at most 86 % of them at any cap and tolerance tried
  with pytest.raises(_Stop):
    evaluate("prism", young=young, grasps=2, tests="pickup", backend="warp", device="cpu", out=tmp_path, progress=False,
             **settings)
  shown = [line for line in capsys.readouterr().err.splitlines() if "fall short of the scene's" in line]
  assert len(shown) == int(warned), shown
  if warned:
    assert shown[0].startswith("notice: at E = 2e+09 Pa the Warp settings (")
