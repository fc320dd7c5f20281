"""squeeze_dist and gripper_sep are pad-to-surface separations: free of the contacts' penetration
and of the step's travel at first contact (MuJoCo C, the prism squeezed across its 3 cm side)."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from mjdefgrasp.backends import mujoco_c
from mjdefgrasp.dataset.schema import GraspStatus
from mjdefgrasp.material import Material
from mjdefgrasp.mesh import primitives
from mjdefgrasp.mesh.source import load_object
from mjdefgrasp.protocol.config import ProtocolConfig
from mjdefgrasp.scene.build import SceneConfig, build_scene

# test_pickup's centred top-down grasp: hand x (closing) = world y, across the 3 cm side.
TOP_DOWN = np.array([0.0, 0.70710678, 0.70710678, 0.0])
CENTRED = np.r_[0.0, 0.0, 0.106, TOP_DOWN]
PRISM_SIDE = float(primitives.prism().extents[1])  # [m]


@functools.cache
def _squeezed(young: float, timestep: float) -> tuple[dict, np.ndarray]:
  """(feature row, each pad's contact depth [m]) at F_p of the centred grasp."""
  config = SceneConfig().with_timestep(timestep)
  gm = mujoco_c.prepare(build_scene(load_object("prism"), Material(young=young), config=config), ProtocolConfig())
  pose = CENTRED.copy()
  pose[:3] += gm.offset
  run = mujoco_c.GraspRun(gm, pose)
  result = mujoco_c.PickupResult(status=GraspStatus.OK)
  assert mujoco_c._squeeze(run, result), result.failure_reason
  return result.features, run.contacts().depth


def test_a_stiff_object_squeezes_no_further_than_its_contacts():
  features, depth = _squeezed(2e9, 1e-3)
  # At E = 2e9 Pa the prism barely deforms under F_p, but each pad sinks a few hundredths of a mm
  # into it (soft contacts): a joint-only separation would count that sinking as squeeze.
  assert depth.sum() > 5e-5
  assert abs(features["squeeze_dist"]) < 1e-5
  # and the pads sit on its surface: its width plus the flex's collision radius on each side
  width = PRISM_SIDE + 2 * SceneConfig().flex_radius
  assert features["gripper_sep"] == pytest.approx(width, abs=2e-5)


def test_squeeze_features_do_not_follow_the_step():
  at_1ms, _ = _squeezed(2e5, 1e-3)
  at_2ms, _ = _squeezed(2e5, 2e-3)
  # a closing finger travels ~0.07 mm a millisecond: a separation read one step after the
  # collision found the contact would move with the step by about that much
  assert at_1ms["squeeze_dist"] > 1e-4
  assert at_2ms["squeeze_dist"] == pytest.approx(at_1ms["squeeze_dist"], rel=0.1)
  assert at_2ms["gripper_sep"] == pytest.approx(at_1ms["gripper_sep"], abs=1e-5)
