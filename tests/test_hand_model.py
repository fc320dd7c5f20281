"""The hand's MJCF: dimensions, masses, joints, attachment, platform exclusion, actuator frames."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from mjdefgrasp import _paths
from mjdefgrasp.errors import InputError
from mjdefgrasp.hand import attach, control, mjcf, pad_mesh, rotations, target
from mjdefgrasp.hand.geometry import FRANKA

OPTION = (
  '<option integrator="discrete" solver="CG" cone="elliptic" impratio="10" tolerance="1e-6"'
  ' iterations="1000" timestep="0.001"/>'
)
HAND_DIR = _paths.models_dir() / "franka_hand"
TILTED = rotations.normalize(np.array([0.9, 0.2, -0.3, 0.1]))


def _pad_vertices_in_hand(model, data, geom: int, hand_body: int) -> np.ndarray:
  mesh = model.geom_dataid[geom]
  adr, num = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
  local = model.mesh_vert[adr : adr + num]
  world = data.geom_xpos[geom] + local @ data.geom_xmat[geom].reshape(3, 3).T
  hand_rot = data.xmat[hand_body].reshape(3, 3)
  return (world - data.xpos[hand_body]) @ hand_rot


def _scene(pose, *, platform_xml: str = "", **attach_kwargs):
  spec = mujoco.MjSpec.from_string(f"<mujoco>{OPTION}<worldbody>{platform_xml}</worldbody></mujoco>")
  handles = attach.attach_hand(spec, pose_world=np.asarray(pose, dtype=float), **attach_kwargs)
  model = spec.compile()
  return model, mujoco.MjData(model), handles.ids(model)


def test_generated_files_are_current():
  assert (HAND_DIR / "hand.xml").read_text() == mjcf.hand_xml(FRANKA)
  vertices, faces = mjcf.pad_mesh_data(FRANKA)
  text = (HAND_DIR / "assets" / mjcf.PAD_MESH_FILE).read_text()
  v = np.array([[float(x) for x in line.split()[1:]] for line in text.splitlines() if line.startswith("v ")])
  f = np.array([[int(x) for x in line.split()[1:]] for line in text.splitlines() if line.startswith("f ")])
  np.testing.assert_allclose(v, vertices, atol=1e-9)
  np.testing.assert_array_equal(f - 1, faces)


def test_pad_mesh_is_a_filleted_box():
  half = np.array([0.002, 0.009, 0.011])
  vertices, faces = pad_mesh.filleted_box(half, 0.0015)
  np.testing.assert_allclose(vertices.max(axis=0), half, atol=1e-12)
  np.testing.assert_allclose(vertices.min(axis=0), -half, atol=1e-12)
  # Every vertex lies on the rounded surface: distance to the core box equals the fillet.
  core = half - 0.0015
  outside = np.maximum(np.abs(vertices) - core, 0.0)
  np.testing.assert_allclose(np.linalg.norm(outside, axis=1), 0.0015, atol=1e-12)
  # Outward winding: the divergence theorem gives the positive enclosed volume, just under the
  # exact Minkowski volume abc + 2r(ab + bc + ca) + πr²(a + b + c) + 4πr³/3 (facetted fillets).
  a, b, c = (vertices[faces[:, k]] for k in range(3))
  volume = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0
  x, y, z = 2 * core
  r = 0.0015
  exact = x * y * z + 2 * r * (x * y + y * z + z * x) + np.pi * r**2 * (x + y + z) + 4 / 3 * np.pi * r**3
  assert 0.99 * exact < volume < exact
  with pytest.raises(InputError):
    pad_mesh.filleted_box(half, 0.003)


def test_standalone_model_dimensions_and_masses():
  model = mujoco.MjModel.from_xml_path(str(HAND_DIR / "hand.xml"))
  data = mujoco.MjData(model)
  mujoco.mj_forward(model, data)
  ids = attach.HandHandles(prefix="", geometry=FRANKA).ids(model)
  assert model.nq == 9 and model.nv == 8 and model.nu == 8
  np.testing.assert_allclose(model.jnt_range[ids.finger_joints], [[0.0, 0.04]] * 2)
  np.testing.assert_allclose(data.qpos[ids.finger_qpos], 0.04)  # open at qpos0
  np.testing.assert_allclose(model.body_subtreemass[ids.hand_body], 1.0, rtol=1e-9)
  np.testing.assert_allclose(model.body_mass[ids.finger_bodies], FRANKA.finger_mass)
  np.testing.assert_allclose(model.body_gravcomp[[ids.hand_body, *ids.finger_bodies]], 1.0)
  np.testing.assert_allclose(data.xpos[ids.finger_bodies, 2], FRANKA.finger_base_z)
  for f, side in enumerate((1.0, -1.0)):
    pad = _pad_vertices_in_hand(model, data, ids.pad_geoms[f], ids.hand_body)
    np.testing.assert_allclose(pad[:, 2].max(), FRANKA.distal_edge_z, atol=1e-9)
    np.testing.assert_allclose(pad[:, 2].max() - pad[:, 2].min(), FRANKA.pad_length, atol=1e-9)
    face = (side * pad[:, 0]).min()
    np.testing.assert_allclose(face, 0.04, atol=1e-9)  # contact face at x = ±q
  # Nothing of the finger reaches past the distal edge.
  assert np.max(data.geom_xpos[:, 2] + model.geom_aabb[:, 5]) <= FRANKA.distal_edge_z + 1e-9


def test_finger_joint_is_pad_distance_and_opening():
  model, data, ids = _scene([0.1, 0.2, 0.3, *TILTED], platform=None)
  data.qpos[ids.finger_qpos] = [0.013, 0.0]
  mujoco.mj_forward(model, data)
  left = _pad_vertices_in_hand(model, data, ids.pad_geoms[0], ids.hand_body)
  right = _pad_vertices_in_hand(model, data, ids.pad_geoms[1], ids.hand_body)
  np.testing.assert_allclose(left[:, 0].min(), 0.013, atol=1e-9)
  np.testing.assert_allclose(right[:, 0].max(), 0.0, atol=1e-9)
  opening = 2 * model.jnt_range[ids.finger_joints[0], 1]
  assert opening == pytest.approx(0.08)


def test_attach_sets_pose_prefix_and_other_geometry():
  geometry = dataclasses.replace(FRANKA, distal_edge_z=0.12, pad_length=0.03)
  pose = np.array([0.1, -0.2, 0.3, *TILTED])
  model, data, ids = _scene(pose, prefix="a/", geometry=geometry, platform=None)
  mujoco.mj_forward(model, data)
  assert model.body(ids.hand_body).name == "a/hand"
  np.testing.assert_allclose(data.qpos[:7], pose)
  pad = _pad_vertices_in_hand(model, data, ids.pad_geoms[0], ids.hand_body)
  np.testing.assert_allclose(pad[:, 2].max(), 0.12, atol=1e-9)
  np.testing.assert_allclose(data.site_xpos[ids.distal_site], pose[:3] + rotations.rotate(TILTED, [0, 0, 0.12]))


def test_attach_rejects_bad_input():
  spec = mujoco.MjSpec.from_string("<mujoco><worldbody/></mujoco>")
  with pytest.raises(InputError):
    attach.attach_hand(spec, pose_world=np.array([0, 0, 0, 0, 0, 0, 0.0]), platform=None)
  with pytest.raises(InputError):
    attach.attach_hand(spec, pose_world=np.zeros(6), platform=None)
  with pytest.raises(InputError, match="platform"):
    attach.attach_hand(spec, pose_world=np.array([0, 0, 0, 1, 0, 0, 0.0]))


@pytest.mark.parametrize("platform_in_world", [False, True])
def test_hand_never_touches_platform(platform_in_world):
  # Palm and fingers overlap the platform box; a free sphere resting on it still touches it.
  box = '<geom name="platform" type="box" size="0.2 0.2 0.02"/>'
  platform = box if platform_in_world else f'<body name="platform" mocap="true">{box}</body>'
  ball = '<body pos="0.15 0.15 0.03"><freejoint/><geom name="ball" type="sphere" size="0.011"/></body>'
  model, data, ids = _scene([0, 0, -0.03, 1, 0, 0, 0], platform_xml=platform + ball, prefix="h/")
  mujoco.mj_forward(model, data)
  hand_geoms = np.flatnonzero(np.isin(model.geom_bodyid, [ids.hand_body, *ids.finger_bodies]))
  platform_geom = model.geom("platform").id
  pairs = [tuple(c.geom) for c in data.contact[: data.ncon]]
  assert not [p for p in pairs if platform_geom in p and set(p) & set(hand_geoms)]
  assert (platform_geom, model.geom("ball").id) in pairs or (model.geom("ball").id, platform_geom) in pairs


def test_drive_motors_apply_world_force_and_torque():
  model, data, ids = _scene([0.0, 0.0, 0.5, *TILTED], platform=None)
  ctrl = np.array([1.0, -2.0, 3.0, 0.1, 0.2, -0.3])
  data.ctrl[ids.hand_actuators] = ctrl
  mujoco.mj_forward(model, data)
  rot = data.xmat[ids.hand_body].reshape(3, 3)
  qfrc = data.qfrc_actuator[ids.free_dof : ids.free_dof + 6]
  np.testing.assert_allclose(qfrc[:3], ctrl[:3], atol=1e-12)  # world force at the origin
  np.testing.assert_allclose(rot @ qfrc[3:], ctrl[3:], atol=1e-12)  # world torque (dofs are local)
  data.ctrl[:] = 0
  data.ctrl[ids.finger_actuators] = 5.0
  mujoco.mj_forward(model, data)
  np.testing.assert_allclose(data.qfrc_actuator[ids.finger_dofs], -5.0)  # closing = decreasing q


def test_gravcomp_hand_floats_still():
  model = mujoco.MjModel.from_xml_path(str(HAND_DIR / "scene.xml"))
  data = mujoco.MjData(model)
  mujoco.mj_resetDataKeyframe(model, data, 0)
  mujoco.mj_forward(model, data)
  start = data.xpos.copy()
  for _ in range(1000):
    mujoco.mj_step(model, data)
  assert np.abs(data.xpos - start).max() < 1e-4  # < 0.1 mm after 1 s under gravity, zero control


def test_freeze_fingers_holds_against_motor():
  pose = np.array([0, 0, 0.5, 1, 0, 0, 0.0])
  model, data, ids = _scene(pose, platform=None)
  data.qpos[ids.finger_qpos] = [0.03, 0.025]
  mujoco.mj_forward(model, data)
  control.freeze_fingers(model, data, ids)
  data.ctrl[ids.finger_actuators] = 20.0
  for _ in range(300):
    control.apply_hand_control(model, data, ids, target.hold(pose), control.HandGains())
    mujoco.mj_step(model, data)
  np.testing.assert_allclose(data.qpos[ids.finger_qpos], [0.03, 0.025], atol=2e-4)
  control.release_fingers(model, data, ids)
  for _ in range(300):
    mujoco.mj_step(model, data)
  assert np.all(data.qpos[ids.finger_qpos] < 0.005)  # motors close the fingers again



def test_finger_force_cap_beyond_the_motor_range_is_refused():
  # MuJoCo clamps a motor's control at its ctrlrange, so a larger cap would silently not apply
  from mjdefgrasp import Material
  from mjdefgrasp.backends import mujoco_c
  from mjdefgrasp.mesh.source import load_object
  from mjdefgrasp.protocol.config import ProtocolConfig, SqueezeConfig
  from mjdefgrasp.scene.build import build_scene

  scene = build_scene(load_object("prism"), Material(young=2e5))
  with pytest.raises(InputError, match=rf"max_finger_force must be in \(0, {mjcf.FINGER_FORCE_MAX:g}\] N"):
    mujoco_c.prepare(scene, ProtocolConfig(squeeze=SqueezeConfig(max_finger_force=1.5 * mjcf.FINGER_FORCE_MAX)))
  with pytest.raises(InputError, match="max_finger_force must be a finite number > 0"):
    SqueezeConfig(max_finger_force=0.0)
