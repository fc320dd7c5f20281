"""`evaluate(warp_tolerance=..., warp_iterations=...)` reach every Warp batch and keep their runs apart
from the scene's."""

import pytest

pytest.importorskip("mujoco_warp")

from mjdefgrasp.api import evaluate  # noqa: E402
from mjdefgrasp.backends import warp_dynamic  # noqa: E402


class _Stop(Exception):
  pass


@pytest.mark.parametrize("setting, value", [("tolerance", 1e-4), ("iterations", 100)])
def test_warp_solver_setting_reaches_the_battery_batch(monkeypatch, tmp_path, setting, value):
  other = {"tolerance": "iterations", "iterations": "tolerance"}[setting]
  seen = {}

  def battery(prepared, poses, protocol, **options):
    seen.update(options, nworld=len(poses))
    raise _Stop

  monkeypatch.setattr(warp_dynamic, "run_battery_batch", battery)
  hashes = []
  for given in (None, value):
    out = tmp_path / f"run_{given}"
    with pytest.raises(_Stop):
      evaluate("prism", grasps=2, tests="pickup", backend="warp", device="cpu", **{f"warp_{setting}": given}, out=out,
               progress=False)
    assert seen[setting] == given and seen[other] is None and seen["nworld"] == 2
    hashes.append((out / "config.hash").read_text())
  # a resumed run never mixes grasps simulated at another solver tolerance or iteration cap
  assert hashes[0] != hashes[1]
