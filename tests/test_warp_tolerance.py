"""`evaluate(warp_tolerance=..., warp_iterations=...)` reach every Warp batch and keep their runs apart
from the scene's."""

import pytest

pytest.importorskip("mujoco_warp")

from mjdefgrasp.api import evaluate  # noqa: E402
from mjdefgrasp.backends import warp_dynamic  # noqa: E402


class _Stop(Exception):
  pass


def test_warp_tolerance_reaches_the_battery_batch(monkeypatch, tmp_path):
  seen = {}

  def battery(prepared, poses, protocol, **options):
    seen.update(options, nworld=len(poses))
    raise _Stop

  monkeypatch.setattr(warp_dynamic, "run_battery_batch", battery)
  hashes = []
  for tolerance in (None, 1e-4):
    out = tmp_path / f"run_{tolerance}"
    with pytest.raises(_Stop):
      evaluate("prism", grasps=2, tests="pickup", backend="warp", device="cpu", warp_tolerance=tolerance, out=out,
               progress=False)
    assert seen["tolerance"] == tolerance and seen["nworld"] == 2
    hashes.append((out / "config.hash").read_text())
  # a resumed run never mixes grasps simulated at another solver tolerance
  assert hashes[0] != hashes[1]


def test_warp_iterations_reach_the_battery_batch(monkeypatch, tmp_path):
  seen = {}

  def battery(prepared, poses, protocol, **options):
    seen.update(options)
    raise _Stop

  monkeypatch.setattr(warp_dynamic, "run_battery_batch", battery)
  hashes = []
  for cap in (None, 100):
    out = tmp_path / f"run_{cap}"
    with pytest.raises(_Stop):
      evaluate("prism", grasps=2, tests="pickup", backend="warp", device="cpu", warp_iterations=cap, out=out, progress=False)
    assert seen["iterations"] == cap and seen["tolerance"] is None
    hashes.append((out / "config.hash").read_text())
  assert hashes[0] != hashes[1]
