"""The Warp backend's float32 collider setting on the contact behind a Warp-only divergence.

`tools/warp_ccd_repro.py` holds the recorded pair: one tetrahedron of the prism whose lower edge
lies flat on the platform box. At MuJoCo's default collider tolerance MuJoCo Warp returns that
contact with the right depth but a NaN point and a zero normal; through the backend's
`put_warp_model` it must agree with MuJoCo C's float64 contact.
"""

import importlib.util
import pathlib

import mujoco
import pytest

pytest.importorskip("mujoco_warp")

from mjdefgrasp.backends import warp as warp_backend  # noqa: E402

TOOL = pathlib.Path(__file__).resolve().parents[1] / "tools" / "warp_ccd_repro.py"


@pytest.fixture(scope="module")
def repro():
  spec = importlib.util.spec_from_file_location("warp_ccd_repro", TOOL)
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
  return module


def test_recorded_contact_agrees_with_mujoco_c_through_the_backend(repro):
  m = repro._model(repro.ELEMENT)
  d = mujoco.MjData(m)
  mujoco.mj_forward(m, d)
  c = repro._c_contacts(d)
  w = repro._warp_contacts(m, d, "cpu")
  assert len(c) == 1
  assert repro._disagreements(c, w, repro.ELEMENT, warp_backend.WARP_CCD_TOLERANCE) == [], (c, w)


def test_put_warp_model_only_raises_the_collider_tolerance(repro):
  m = repro._model(repro.ELEMENT)
  for scene_tolerance, expected in ((1e-6, warp_backend.WARP_CCD_TOLERANCE), (1e-3, 1e-3)):
    m.opt.ccd_tolerance = scene_tolerance
    mw = warp_backend.put_warp_model(m)
    assert mw.opt.ccd_tolerance.numpy()[0] == pytest.approx(expected)
    assert mw.opt.warn_overflow == 0
