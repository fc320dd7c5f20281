"""finger_contacts: closing-axis normal forces against the motor force, on a rigid box and a flex cube."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from mjdefgrasp.errors import InputError
from mjdefgrasp.hand import attach, control, rotations, sensing, target

FLEX_OPTION = (
  '<option integrator="discrete" solver="CG" cone="elliptic" impratio="10" tolerance="1e-6"'
  ' iterations="1000" timestep="0.001"/>'
)
# Rigid box on the pad mesh: multiccd gives a contact patch instead of one point per pad.
OPTION = FLEX_OPTION.replace("/>", '><flag multiccd="enable"/></option>')
CUBE = 0.04  # edge [m]
HEIGHT = 0.3  # [m] of the object's centre
# Hand pointing down at the object, closing axis along world x (pad centres on the object centre).
DOWN = np.array([0.0, 1.0, 0.0, 0.0])
SETTLE_STEPS = 600
AVERAGE_STEPS = 200


def _pose(quat, pad_centre_z):
  return np.array([*(np.array([0, 0, HEIGHT]) - rotations.rotate(quat, [0, 0, pad_centre_z])), *quat])


def _squeeze(scene_xml: str, quat, force: float, object_of):
  """Squeezes the object at `force` per finger; object_of(model) -> finger_contacts' object kwargs."""
  spec = mujoco.MjSpec.from_string(scene_xml)
  handles = attach.attach_hand(spec, pose_world=_pose(quat, 0.101), prefix="h/")
  model = spec.compile()
  data = mujoco.MjData(model)
  ids = handles.ids(model)
  contact_kwargs = object_of(model)
  hold = target.hold(_pose(quat, handles.geometry.pad_centre_z))
  readings = []
  for step in range(SETTLE_STEPS + AVERAGE_STEPS):
    control.apply_hand_control(model, data, ids, hold, control.HandGains())
    data.ctrl[ids.finger_actuators] = force
    mujoco.mj_step(model, data)
    if step >= SETTLE_STEPS:
      readings.append(sensing.finger_contacts(model, data, ids, **contact_kwargs))
  return model, data, ids, readings


def _box_scene():
  box = (
    f'<body name="box" pos="0 0 {HEIGHT}"><freejoint/><geom name="box" type="box"'
    f' size="{CUBE / 2} {CUBE / 2} {CUBE / 2}" mass="0.2" friction="0.7" solref="0.005 1"/></body>'
  )
  platform = '<body name="platform" mocap="true" pos="0 0 -1"><geom type="box" size="0.1 0.1 0.01"/></body>'
  return f"<mujoco>{OPTION}<worldbody>{platform}{box}</worldbody></mujoco>"


@pytest.mark.parametrize("force", [2.0, 10.0, 40.0])
def test_rigid_box_normal_force_equals_motor_force(force):
  # The box hangs between the pads under gravity; at rest each pad's closing-axis force is the
  # motor force (damping is zero at rest, the joint is off its limits).
  box = lambda model: {"object_geoms": [model.geom("box").id]}
  model, data, ids, readings = _squeeze(_box_scene(), DOWN, force, box)
  mean = np.mean([r.normal_force for r in readings], axis=0)
  np.testing.assert_allclose(mean, force, rtol=0.05)
  assert all(r.in_contact.all() for r in readings)
  assert np.all(data.qpos[ids.finger_qpos] > 0.015)  # the pads stopped at the box, not the limit


def test_flex_cube_contacts_on_both_pads():
  # Paper material at E = 2e5 Pa; hand approaching horizontally (+y world), closing along x.
  flex = f'''
    <flexcomp name="object" type="grid" count="4 4 4" spacing="{CUBE / 3} {CUBE / 3} {CUBE / 3}"
              pos="0 0 {HEIGHT}" dim="3" radius="0.0005" mass="0.064">
      <elasticity young="2e5" poisson="0.3" damping="0.002"/>
      <contact condim="3" friction="0.7" solref="0.005 1" selfcollide="none"/>
      <edge equality="false"/>
    </flexcomp>'''
  platform = (
    f'<body name="platform" mocap="true" pos="0 0 {HEIGHT - CUBE / 2 - 0.005}">'
    '<geom name="platform" type="box" size="0.1 0.1 0.005"/></body>'
  )
  scene = f"<mujoco>{FLEX_OPTION}<worldbody>{platform}{flex}</worldbody></mujoco>"
  sideways = rotations.from_rotvec(np.array([-0.5 * np.pi, 0.0, 0.0]))
  force = 1.0
  cube = lambda model: {"flex_id": mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_FLEX, "object")}
  model, data, ids, readings = _squeeze(scene, sideways, force, cube)
  last = readings[-1]
  assert np.all(last.count >= 4), last.count
  np.testing.assert_allclose(np.mean([r.normal_force for r in readings], axis=0), force, rtol=0.05)
  # The points lie on the pads' contact faces: |x| ≈ q in the hand frame, inside the pad's extent.
  hand_pos, hand_rot = data.xpos[ids.hand_body], data.xmat[ids.hand_body].reshape(3, 3)
  for f, side in enumerate((1.0, -1.0)):
    local = (last.points[f] - hand_pos) @ hand_rot
    np.testing.assert_allclose(side * local[:, 0], data.qpos[ids.finger_qpos[f]], atol=1.5e-3)
    assert np.all(local[:, 2] > 0.112 - 0.022 - 1e-3) and np.all(np.abs(local[:, 1]) < 0.009 + 1e-3)
  # The platform under the cube touches the flex, never the hand.
  platform_geom = model.geom("platform").id
  hand_geoms = np.flatnonzero(np.isin(model.geom_bodyid, [ids.hand_body, *ids.finger_bodies]))
  pairs = data.contact.geom[: data.ncon]
  assert not np.any(np.isin(pairs, [platform_geom]).any(axis=1) & np.isin(pairs, hand_geoms).any(axis=1))


def test_contacts_per_finger_signs_and_selection():
  # Two contacts on the left pad (one with the finger as side 0, one as side 1), one on the right,
  # one unrelated; frames with the normal along ±x.
  eye = np.eye(3).ravel()
  flipped = (-np.eye(3)).ravel()
  out = sensing.contacts_per_finger(
    contact_geom=np.array([[1, -1], [-1, 1], [-1, 2], [5, -1]]),
    contact_flex=np.array([[-1, 0], [0, -1], [0, -1], [-1, 0]]),
    contact_pos=np.arange(12.0).reshape(4, 3),
    contact_frame=np.stack([flipped, eye, flipped, eye]),
    contact_force=np.array([[3.0, 0, 0, 0, 0, 0], [4.0, 0, 0, 0, 0, 0], [2.0, 1.0, 0, 0, 0, 0], [9.0] + [0] * 5]),
    contact_dist=np.array([-1e-4, -3e-4, 2e-5, -9e-3]),
    finger_geoms=np.array([[1, 7], [2, 8]]),
    closing_direction=np.array([[-1.0, 0, 0], [1.0, 0, 0]]),
    object_flex=0,
  )
  # Left closes along −x: side 0 pushes the object along −x (3 N); as side 1 the object pushes the
  # finger along +x, so the finger pushes the object along −x (4 N). Right: object (side 0) pushes
  # the finger along −x, the finger pushes it along +x (2 N); the tangential 1 N is off-axis here.
  np.testing.assert_allclose(out.normal_force, [7.0, 2.0])
  np.testing.assert_array_equal(out.count, [2, 1])
  np.testing.assert_allclose(out.points[1], [[6.0, 7.0, 8.0]])
  # depth: the finger's deepest contact; a contact inside its margin but not touching is 0 deep
  np.testing.assert_allclose(out.depth, [3e-4, 0.0])
  with pytest.raises(InputError):
    sensing.contacts_per_finger(
      contact_geom=np.zeros((0, 2)), contact_flex=np.zeros((0, 2)), contact_pos=np.zeros((0, 3)),
      contact_frame=np.zeros((0, 9)), contact_force=np.zeros((0, 6)), contact_dist=np.zeros(0), finger_geoms=np.array([[1], [2]]),
      closing_direction=np.eye(3)[:2],
    )
