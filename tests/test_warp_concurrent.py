"""Several (object, E) batteries at once (warp.run_concurrently): interleaved host loops give each
battery exactly what it gets alone. On Warp's CPU device the loops alternate at each chunk; on
CUDA each also runs on its own stream (measured by `bash tools/gpu_session.sh concurrent`)."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from mjdefgrasp.material import Material
from mjdefgrasp.protocol.dynamic import DynamicConfig
from mjdefgrasp.scene.build import build_scene

pytest.importorskip("mujoco_warp")
wp = pytest.importorskip("warp")

from mjdefgrasp.backends import warp as warp_backend  # noqa: E402
from mjdefgrasp.backends import warp_dynamic  # noqa: E402

from test_backend_warp import CONTINUOUS, CPU_ITERATIONS, FEATURES, POSES, PROTOCOL, box_object  # noqa: E402

MODULI = (2e5, 2e6)  # [Pa]: two units whose results differ, so a mix-up between them shows
OPTIONS = dict(
  tests={"pickup", "linear"}, dynamic=DynamicConfig(fork_delay=0.03),  # the short protocol holds 0.05 s
  device="cpu", iterations=CPU_ITERATIONS, directions=np.array([0]),
)


@pytest.fixture(scope="module")
def units(tmp_path_factory):
  obj = box_object(tmp_path_factory.mktemp("box"))
  return [warp_backend.prepare(build_scene(obj, Material(young=e)), PROTOCOL) for e in MODULI]


def _same(a: float, b: float) -> bool:
  return (np.isnan(a) and np.isnan(b)) or a == b


def test_concurrent_batteries_match_each_battery_alone(units):
  alone = [warp_dynamic.run_battery_batch(unit, POSES[:1], PROTOCOL, **OPTIONS) for unit in units]
  ended, finished = [], []
  loops = [
    warp_dynamic.battery_steps(unit, POSES[:1], PROTOCOL, on_batch=lambda name, _, k=k: ended.append((k, name)), **OPTIONS)
    for k, unit in enumerate(units)
  ]
  together = warp_backend.run_concurrently(loops, device="cpu", on_done=lambda k, _: finished.append(k))

  assert sorted(finished) == [0, 1]
  # interleaved, not one after the other: the second unit's pickup ended before the first unit's battery did
  assert ended.index((1, "pickup")) < ended.index((0, "linear")), ended
  for (results_a, runs_a, reports_a), (results_b, runs_b, reports_b) in zip(alone, together):
    assert [r.status for r in results_a] == [r.status for r in results_b]
    for a, b in zip(results_a, results_b):
      for name in CONTINUOUS:
        assert _same(getattr(a, name), getattr(b, name)), name
      for name in FEATURES:
        assert _same(a.features[name], b.features[name]), name
      np.testing.assert_array_equal(a.arrays["positions_at_force"], b.arrays["positions_at_force"])
    assert runs_a.keys() == runs_b.keys() and runs_a
    for key in runs_a:
      for direction, run in runs_a[key].items():
        assert _same(run.failure_acceleration, runs_b[key][direction].failure_acceleration)
    assert {name: r.steps for name, r in reports_a.items()} == {name: r.steps for name, r in reports_b.items()}
  # the units differ, so the comparison above tells them apart
  assert alone[0][0][0].deformation_max != alone[1][0][0].deformation_max


def test_fixed_solve_loops_give_what_conditional_loops_give(units):
  """graph_conditional=False (MuJoCo Warp's solve loops run to their caps, converged worlds idle
  in them) changes the cost of a step, not its result."""
  unit = units[0]
  default, fixed = (
    warp_dynamic.run_battery_batch(unit, POSES[:2], PROTOCOL, graph_conditional=flag, **OPTIONS) for flag in (None, False)
  )
  for a, b in zip(default[0], fixed[0]):
    assert a.status == b.status
    for name in CONTINUOUS:
      assert _same(getattr(a, name), getattr(b, name)), name
    np.testing.assert_array_equal(a.arrays["positions_at_force"], b.arrays["positions_at_force"])
  assert default[1].keys() == fixed[1].keys() and default[1]
  for key, runs in default[1].items():
    for direction, run in runs.items():
      assert _same(run.failure_acceleration, fixed[1][key][direction].failure_acceleration)
  assert {n: r.steps for n, r in default[2].items()} == {n: r.steps for n, r in fixed[2].items()}


def test_read_on_stream_reads_what_numpy_reads():
  rng = np.random.default_rng(0)
  with wp.ScopedDevice("cpu"):
    for values, dtype in ((rng.integers(0, 1 << 20, (3, 5)).astype(np.int32), int), (rng.normal(size=(4, 2, 3)).astype(np.float32), wp.vec3)):
      array = wp.array(values, dtype=dtype)
      read = warp_backend.read_on_stream(array)
      assert read.dtype == values.dtype and read.shape == values.shape
      np.testing.assert_array_equal(read, values)
      values[...] = 0  # the result is a copy: neither the source nor the device array shows through
      array.zero_()
      assert np.any(read != 0)


def test_a_failing_battery_stops_the_others(units):
  def broken():
    yield
    raise RuntimeError("this battery broke")

  finished = []
  with pytest.raises(RuntimeError, match="this battery broke"):
    warp_backend.run_concurrently(
      [broken(), warp_dynamic.battery_steps(units[0], POSES[:1], PROTOCOL, **OPTIONS)], device="cpu",
      on_done=lambda k, _: finished.append(k),
    )
  assert finished == []


def test_a_study_runs_an_objects_moduli_in_one_call_and_files_each_under_its_own(tmp_path, monkeypatch):
  """moduli_per_call = 0: one evaluate call runs both moduli side by side; the study publishes
  each unit's rows under its own modulus and, run again, has nothing left to do."""
  from mjdefgrasp import api
  from mjdefgrasp.dataset import study

  box_object(tmp_path)  # writes box.msh
  np.save(tmp_path / "grasps.npy", POSES[:1])
  (tmp_path / "study.toml").write_text(f"""
objects = ["box.msh"]
moduli = {list(MODULI)}
grasps = "grasps.npy"
tests = ["pickup"]
backend = "warp"
moduli_per_call = 0
out = "out"

[warp]
iterations = {CPU_ITERATIONS}

[protocol]
squeeze.closing_speed = {PROTOCOL.squeeze.closing_speed}
squeeze.force_ramp_time = {PROTOCOL.squeeze.force_ramp_time}
pickup.hold_time = {PROTOCOL.pickup.hold_time}
pickup.platform_drop = {PROTOCOL.pickup.platform_drop}
""")
  config = study.load_config(tmp_path / "study.toml")
  calls = []
  evaluate = api.evaluate

  @functools.wraps(evaluate)  # keeps the signature the study inspects
  def counted(*args, **kwargs):
    calls.append(kwargs["young"])
    return evaluate(*args, **kwargs)

  monkeypatch.setattr(api, "evaluate", counted)
  report = study.run(config, progress=False)
  assert calls == [MODULI] and sorted(report.ran) == ["box_E2e5", "box_E2e6"]
  assert (config.out / "units" / "box_E2e5+box_E2e6" / "results.parquet").is_file()
  table = study.read_table(config.out).set_index("young")
  assert sorted(table.index) == sorted(MODULI) and (table.status == "ok").all()
  # each unit's rows are its own: the same squeeze deforms the softer box more (a swap reverses it)
  assert table.loc[MODULI[0], "deformation_max"] > 2 * table.loc[MODULI[1], "deformation_max"]

  again = study.run(config, progress=False)
  assert again.ran == () and calls == [MODULI]
