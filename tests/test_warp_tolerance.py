"""`evaluate(warp_tolerance=...)` reaches every Warp batch and keeps its runs apart from the scene's."""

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
