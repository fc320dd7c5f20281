"""The primitive squeeze-and-hold case of the stability tests: the shipped primitive in the real
pipeline (build_scene → load_spec → attach_hand, the hand held by its task-space controller),
each finger pushing up to 10 F_p / 2 over 1 s and holding it for 1 s at the production step."""

from __future__ import annotations

import mujoco
import numpy as np

from mjdefgrasp.hand import control, sensing, target
from mjdefgrasp.hand.attach import attach_hand
from mjdefgrasp.material import Material
from mjdefgrasp.mesh.source import load_object
from mjdefgrasp.scene.build import FLEX_NAME, build_scene
from mjdefgrasp.scene.load import load_spec

DURATION = 2.0  # [s]: 1 s force ramp, 1 s hold
GRAVITY = 9.81  # [m/s²]
FORCE_MULTIPLE = 10.0  # squeeze up to 10 F_p

PAD_CENTRE_Z = 0.101  # pad centres in the hand frame [m] (distal edge 0.112 − half the 22 mm pad)
MAX_OPENING_HALF = 0.04  # finger travel from the centre line [m]
# Where the pad centres sit: a depth below the object's top [m], or None for mid-height.
PAD_DEPTH = {"prism": 0.015, "spheroid": None, "cup": 0.015}
# Hand frame in the world for a top grasp closing along world y: x_hand = +y, y_hand = +x,
# z_hand (approach) = −z.
TOP_GRASP_ROTATION = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
# Runaway bound on flex vertex speeds [m/s]: measured ≤ 1.6 m/s (prism and spheroid at 2e4 Pa,
# where a few contact nodes chatter at 0.1-1 m/s through the hold); an unstable step grows
# them without bound.
MAX_NODE_SPEED = 5.0
# At the end of the hold each finger is quasi-static: its contact force balances its motor.
FORCE_BALANCE_RTOL = 0.05


def _top_grasp_pose(nodes: np.ndarray, depth: float | None) -> np.ndarray:
  """Hand pose [p, quat] whose pad centres are at x = y = 0 and the chosen height."""
  top, bottom = nodes[:, 2].max(), nodes[:, 2].min()
  pad_z = 0.5 * (top + bottom) if depth is None else top - depth
  quat = np.zeros(4)
  mujoco.mju_mat2Quat(quat, TOP_GRASP_ROTATION.ravel())
  return np.r_[0.0, 0.0, pad_z + PAD_CENTRE_Z, quat]


def _squeeze_primitive(primitive: str, young: float) -> dict:
  material = Material(young=young)
  scene = build_scene(load_object(primitive), material)
  spec = load_spec(scene)
  nodes = scene.object.tet.nodes + scene.offset
  pose = _top_grasp_pose(nodes, PAD_DEPTH[primitive])
  handles = attach_hand(spec, pose_world=pose)
  m = spec.compile()
  assert m.nplugin == 1  # the co-rotational plugin is bound to the object
  d = mujoco.MjData(m)
  ids = handles.ids(m)
  mujoco.mj_forward(m, d)
  pads = d.site_xpos[ids.pad_sites]
  # the pads face the object across world y at the intended height, clear of it
  np.testing.assert_allclose(pads[:, 2], pose[2] - PAD_CENTRE_Z, atol=1e-9)
  np.testing.assert_allclose(np.sort(pads[:, 1]), [-MAX_OPENING_HALF, MAX_OPENING_HALF], atol=1e-9)
  assert np.abs(nodes[:, 1]).max() < MAX_OPENING_HALF

  flex = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_FLEX, FLEX_NAME)
  bodies = m.flex_vertbodyid[m.flex_vertadr[flex] : m.flex_vertadr[flex] + m.flex_vertnum[flex]]
  dofs = np.concatenate([np.arange(m.body_dofadr[b], m.body_dofadr[b] + m.body_dofnum[b]) for b in bodies])
  f_p = 1.3 * scene.mass * GRAVITY / material.friction  # total squeeze at the paper's target [N]
  f_finger = 0.5 * FORCE_MULTIPLE * f_p
  hold = target.hold(pose[None])
  gains = control.HandGains()
  steps = int(round(DURATION / m.opt.timestep))
  vertex_mass = np.repeat(m.body_mass[bodies], 3)
  # Energy bound: the object's kinetic energy cannot exceed the work the fingers can do on it
  # (force × full travel each) plus its weight falling its own height; numerical energy gain can.
  height = nodes[:, 2].max() - nodes[:, 2].min()
  max_kinetic = 2.0 * f_finger * MAX_OPENING_HALF + scene.mass * GRAVITY * height
  max_speed = kinetic = 0.0
  for i in range(steps):
    ramp = min(1.0, i * m.opt.timestep / (0.5 * DURATION))
    d.ctrl[ids.finger_actuators] = f_finger * ramp
    control.apply_hand_control(m, d, handles, hold, gains)
    mujoco.mj_step(m, d)
    speed = np.abs(d.qvel[dofs]).max()
    if not (np.isfinite(d.qpos).all() and np.isfinite(speed)):
      return {"nan_at": i * m.opt.timestep}
    max_speed = max(max_speed, speed)
    kinetic = max(kinetic, 0.5 * float(vertex_mass @ d.qvel[dofs] ** 2))
  contacts = sensing.finger_contacts(m, d, handles, flex_id=flex)
  return {
      "nan_at": None,
      "max_speed": max_speed,
      "max_kinetic": kinetic,
      "kinetic_bound": max_kinetic,
      "in_contact": contacts.in_contact,
      "normal_force": contacts.normal_force,
      "finger_force": f_finger,
  }




def check_primitive_squeeze(primitive: str, young: float) -> None:
  out = _squeeze_primitive(primitive, young)
  assert out["nan_at"] is None, f"NaN at t = {out['nan_at']} s"
  assert out["max_speed"] < MAX_NODE_SPEED, out
  assert out["max_kinetic"] < out["kinetic_bound"], out
  assert out["in_contact"].all(), out
  np.testing.assert_allclose(out["normal_force"], out["finger_force"], rtol=FORCE_BALANCE_RTOL)
