"""2 s squeeze and hold at the production time step with the co-rotational plugin, without NaN.

Two scenes: a grid cube between box fingers (every paper modulus), and the shipped primitives in
the real pipeline (build_scene → load_spec → attach_hand, the hand held by its task-space
controller). The primitive cases are the prism at all four paper moduli and the spheroid and cup
at 2e4 and 2e9 Pa only, because all 12 cases × 2000 steps are far over 3 min on the 2-core CI
machine. Measured per case with the scene defaults (pytest --durations): prism 23-41 s, spheroid
70 s (2e9) and 144 s (2e4, CG at its 1000-iteration cap for much of the squeeze), cup 90 s (2e9)
and 109 s (2e4); the 8 cases here take ~9 min, all 12 would take ~15 min.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from mjdefgrasp import elasticity
from mjdefgrasp.hand import control, sensing, target
from mjdefgrasp.hand.attach import attach_hand
from mjdefgrasp.material import PAPER_MODULI, Material
from mjdefgrasp.mesh.source import load_object
from mjdefgrasp.scene.build import FLEX_NAME, build_scene
from mjdefgrasp.scene.load import load_spec

from _elasticity_scenes import compile_model, grid_xml

pytestmark = pytest.mark.skipif(not elasticity.is_available(), reason="plugin library not built")

TIMESTEP = 0.001  # [s], the grasp tests' step
DURATION = 2.0  # [s]: 1 s force ramp, 1 s hold
GRAVITY = 9.81  # [m/s²]
FORCE_MULTIPLE = 10.0  # squeeze up to 10 F_p
FINGER_HALF = 0.01  # finger pad half size [m]
FINGER_MASS = 0.02  # [kg]


def _fingers_xml(half_width: float, z: float) -> str:
  gap = half_width + 0.0005 + 0.004  # start 4 mm off the object surface
  fingers = []
  for side, sign in (("left", -1), ("right", 1)):
    x = sign * (gap + 0.004)
    # travel bounded to 60 % of the half width: a finger cannot tunnel through the object
    lo, hi = (0.0, 0.6 * half_width + 0.004) if sign < 0 else (-(0.6 * half_width + 0.004), 0.0)
    fingers.append(f"""
    <body name="{side}" pos="{x} 0 {z}">
      <joint name="{side}" type="slide" axis="1 0 0" range="{lo} {hi}" limited="true" damping="0.5"/>
      <geom type="box" size="0.004 {FINGER_HALF} {FINGER_HALF}" mass="{FINGER_MASS}" friction="0.7"/>
    </body>""")
  return "".join(fingers)


def _squeeze_grid(young: float) -> tuple[bool, float]:
  count, spacing = 4, 0.01
  half = 0.5 * (count - 1) * spacing
  z = half + 0.0006
  mat = Material(young=young, poisson=0.3, damping=0.002)
  bodies = '<geom type="plane" size="0.2 0.2 0.01" friction="0.7"/>' + _fingers_xml(half, z)
  actuators = '<motor joint="left" gear="1"/><motor joint="right" gear="-1"/>'
  xml = grid_xml(mat, count=count, spacing=spacing, pos=(0, 0, z), timestep=TIMESTEP, bodies=bodies, actuators=actuators)
  m = compile_model(xml, mat)
  d = mujoco.MjData(m)
  mass = mat.density * (2 * half) ** 3
  f_p = 1.3 * mass * GRAVITY / mat.friction  # total squeeze at the paper's target [N]
  f_max = FORCE_MULTIPLE * f_p
  steps = int(round(DURATION / TIMESTEP))
  for i in range(steps):
    ramp = min(1.0, i * TIMESTEP / (0.5 * DURATION))
    d.ctrl[:] = 0.5 * f_max * ramp  # each finger pushes with half the total
    mujoco.mj_step(m, d)
    if not np.isfinite(d.qpos).all():
      return False, i * TIMESTEP
  x = d.flexvert_xpos
  squeeze = 1.0 - (x[:, 0].max() - x[:, 0].min()) / (2 * half)
  return bool(np.isfinite(d.qvel).all()), squeeze


@pytest.mark.slow
@pytest.mark.parametrize("young", PAPER_MODULI)
def test_grid_squeeze_and_hold_is_stable(young):
  ok, info = _squeeze_grid(young)
  assert ok, f"NaN at t = {info} s"


# Primitive squeeze (real scene and hand).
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
PRIMITIVE_CASES = [("prism", young) for young in PAPER_MODULI] + [
    (primitive, young) for primitive in ("spheroid", "cup") for young in (2e4, 2e9)
]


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


@pytest.mark.slow
@pytest.mark.parametrize(("primitive", "young"), PRIMITIVE_CASES)
def test_primitive_squeeze_and_hold_is_stable(primitive, young):
  out = _squeeze_primitive(primitive, young)
  assert out["nan_at"] is None, f"NaN at t = {out['nan_at']} s"
  assert out["max_speed"] < MAX_NODE_SPEED, out
  assert out["max_kinetic"] < out["kinetic_bound"], out
  assert out["in_contact"].all(), out
  np.testing.assert_allclose(out["normal_force"], out["finger_force"], rtol=FORCE_BALANCE_RTOL)
