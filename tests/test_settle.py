"""How the object moves on the platform while it settles (protocol.settle, GraspModel.settle)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import trimesh

from mjdefgrasp.backends import mujoco_c
from mjdefgrasp.errors import InputError
from mjdefgrasp.hand import rotations
from mjdefgrasp.material import Material
from mjdefgrasp.mesh.source import load_object
from mjdefgrasp.protocol import settle
from mjdefgrasp.protocol.config import ProtocolConfig, SettleConfig
from mjdefgrasp.scene.build import build_scene


def _cloud(seed=0):
  return np.random.default_rng(seed).uniform(-0.03, 0.03, size=(200, 3)) + [0.0, 0.0, 0.03]


def _turned(nodes, angle, axis):
  axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
  rotation = rotations.to_matrix(rotations.from_rotvec(angle * axis))
  centre = nodes.mean(axis=0)
  return (nodes - centre) @ rotation.T + centre


@pytest.mark.parametrize("degrees", [0.0, 0.05, 3.0, 90.0, 179.0])
def test_motion_is_the_rigid_turn_and_the_horizontal_slide(degrees):
  placed = _cloud()
  moved = _turned(placed, math.radians(degrees), (1.0, 2.0, 0.5)) + [0.002, -0.001, -0.004]
  motion = settle.settle_motion(placed, moved, time=0.3, speed=0.01)
  assert motion.turn == pytest.approx(math.radians(degrees), abs=1e-7)
  assert motion.slide == pytest.approx(math.hypot(0.002, 0.001), abs=1e-12)  # sinking is not sliding
  assert (motion.time, motion.speed) == (0.3, 0.01)


def test_node_speed_and_a_diverged_settle():
  placed = _cloud(2)
  later = placed.copy()
  later[7] += [0.0, 3e-5, 4e-5]
  assert settle.node_speed(placed, later, 1e-3) == pytest.approx(0.05)
  later[3, 1] = np.nan
  motion = settle.settle_motion(placed, later, time=0.4, speed=np.nan)
  assert math.isnan(motion.turn) and math.isnan(motion.slide)


@pytest.fixture(scope="module")
def capsule_on_its_end(tmp_path_factory):
  # A capsule standing on one rounded end: its centre of mass above the end's centre of curvature.
  # Upright, how soon it falls depends on the asymmetry of each fresh fTetWild mesh (one CI run's
  # turned 0.8° in the settle); tilted 5°, its weight acts 2 mm off the support from the start.
  path = tmp_path_factory.mktemp("capsule") / "capsule.stl"
  capsule = trimesh.creation.capsule(height=0.05, radius=0.018, count=[24, 24])
  capsule.apply_transform(trimesh.transformations.rotation_matrix(math.radians(5.0), (1.0, 0.0, 0.0)))
  capsule.export(path)
  return path


@pytest.mark.parametrize("name, young", [("prism", 2e5), ("cylinder", 2e5), ("cylinder", 2e6)])
def test_prepare_records_how_the_object_settled(name, young):
  obj = load_object(name)
  gm = mujoco_c.prepare(build_scene(obj, Material(young=young)), ProtocolConfig())
  motion = gm.settle
  print(f"{name} E={young:g} Pa: turned {math.degrees(motion.turn):.2f} deg, slid {1e3 * motion.slide:.2f} mm"
        f" in {motion.time:g} s, nodes at {motion.speed:.3f} m/s")
  # slow enough at the settling time: no step past it
  assert motion.time == pytest.approx(ProtocolConfig().settle.time) and motion.speed <= SettleConfig().max_speed
  again = settle.settle_motion(obj.tet.nodes + gm.offset, gm.pre_contact_positions, time=motion.time, speed=motion.speed)
  assert again.turn == pytest.approx(motion.turn, rel=1e-6, abs=1e-9)
  assert again.slide == pytest.approx(motion.slide, rel=1e-6, abs=1e-9)
  # resting: well under 1° and 1 mm (the shipped cylinder lies on a facet, not on the edge between
  # two, off which it rolled 4-10° in the settle)
  assert motion.turn < math.radians(1.0) and motion.slide < 1e-3


def test_a_toppling_object_is_refused(capsule_on_its_end):
  # It has turned several degrees within the settling time and falls on past it: its grasp poses,
  # sampled on the mesh standing, would meet it lying.
  with pytest.raises(InputError, match="turned .* deg and slid .* mm on the platform") as error:
    mujoco_c.prepare(build_scene(load_object(capsule_on_its_end), Material(young=2e5)), ProtocolConfig())
  print(error.value)
  assert "\n" not in str(error.value) and str(error.value).startswith("capsule at E = 200000 Pa")


def _prism_settle(**settle_config) -> mujoco_c.GraspModel:
  scene = build_scene(load_object("prism"), Material(young=2e5))
  return mujoco_c.prepare(scene, ProtocolConfig(settle=SettleConfig(**settle_config)))


def test_settling_goes_on_until_the_nodes_are_slow_and_stops_there():
  # The prism's nodes still move at 4-6 mm/s after 20 ms (the drop and the flex's own ringing)
  slow = 0.004
  gm = _prism_settle(time=0.02, max_speed=slow)
  timestep = gm.model.opt.timestep
  assert gm.settle.time > 0.02 + 0.5 * timestep and gm.settle.speed <= slow
  # one step sooner it was still too fast
  sooner = _prism_settle(time=gm.settle.time - timestep, max_speed=math.inf).settle
  assert sooner.time == pytest.approx(gm.settle.time - timestep) and sooner.speed > slow


def test_an_object_still_moving_at_the_most_settling_time_is_refused():
  with pytest.raises(InputError, match=r"still moves at 0\.\d+ m/s after 0\.03 s on the platform"):
    _prism_settle(time=0.02, max_speed=1e-9, max_time=0.03)


def test_refusal_names_the_bound_it_broke():
  config = SettleConfig()
  resting = settle.SettleMotion(time=0.3, turn=math.radians(0.5), slide=1e-4, speed=0.01)
  assert settle.refusal(resting, config) is None
  turned = dataclasses.replace(resting, turn=math.radians(4.0))
  assert "turned 4.0 deg" in settle.refusal(turned, config)
  slid = dataclasses.replace(resting, slide=0.004)
  assert "slid 4.0 mm" in settle.refusal(slid, config)
  moving = dataclasses.replace(resting, speed=0.2)
  assert "still moves at 0.200 m/s" in settle.refusal(moving, config)
  diverged = settle.SettleMotion(time=0.3, turn=math.nan, slide=math.nan, speed=math.nan)
  assert settle.refusal(diverged, config) is None  # each grasp from it fails as diverged instead
