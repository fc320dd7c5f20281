"""Trajectories (finite differences), the controller's feed-forward (against MuJoCo's dynamics) and
closed-loop tracking of the protocol's motions with a gripped rigid box."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from mjdefgrasp.errors import InputError
from mjdefgrasp.hand import attach, control, rotations, target, trajectory

OPTION = (
  '<option integrator="discrete" solver="CG" cone="elliptic" impratio="10" tolerance="1e-6"'
  ' iterations="1000" timestep="0.001"><flag multiccd="enable"/></option>'
)
TILTED = rotations.normalize(np.array([0.9, 0.2, -0.3, 0.1]))
POSE = np.array([0.1, -0.05, 0.3, *TILTED])
POSITION_BOUND = 5e-4  # [m], the controller's stated tracking bound
ANGLE_BOUND = 0.01  # [rad]
BOX_HALF = 0.02  # [m]
BOX_MASS = 0.2  # [kg]
SQUEEZE = 20.0  # per finger [N]
SETTLE = 0.3  # [s] of squeezing before a motion starts


def _angular_velocity_fd(traj, t, h=1e-6):
  q0, q1 = traj(t - h).quat, traj(t + h).quat
  return rotations.to_rotvec(rotations.mul(q1, rotations.conj(q0))) / (2 * h)


def test_rotations_round_trip():
  rng = np.random.default_rng(0)
  v = rng.normal(size=(20, 3))
  v *= (np.pi * rng.uniform(0, 0.99, 20) / np.linalg.norm(v, axis=1))[:, None]
  q = rotations.from_rotvec(v)
  np.testing.assert_allclose(rotations.to_rotvec(q), v, atol=1e-12)
  np.testing.assert_allclose(rotations.to_rotvec(-q), v, atol=1e-12)
  a, b = q[:10], q[10:]
  np.testing.assert_allclose(
    rotations.to_matrix(rotations.mul(a, b)), rotations.to_matrix(a) @ rotations.to_matrix(b), atol=1e-12
  )
  mat = np.zeros(9)
  mujoco.mju_quat2Mat(mat, q[0])
  np.testing.assert_allclose(rotations.to_matrix(q[0]).ravel(), mat, atol=1e-12)


@pytest.mark.parametrize("shapes", [((3,), (3,)), ((5, 3), (5, 3)), ((5, 3), (1, 3)), ((3,), (4, 5, 3))])
def test_cross_is_numpys_to_the_bit(shapes):
  # The controllers use rotations.cross for speed; their results must not move by one ulp.
  rng = np.random.default_rng(1)
  a, b = (rng.normal(size=s) * 10.0 ** rng.integers(-6, 6, size=s) for s in shapes)
  np.testing.assert_array_equal(rotations.cross(a, b), np.cross(a, b))


TRAJECTORIES = {
  "rotation": lambda t: trajectory.rotate_about_axis(
    t, pose0=POSE, axis=[1, 1, 0], pivot=[0.13, -0.03, 0.26], angular_speed=3.0, max_angle=np.pi,
    spin_up_time=0.05,
  ),
  "linear": lambda t: trajectory.linear_jerk_ramp(
    t, pose0=POSE, direction=[0.3, -1, 0.5], jerk=1000.0, max_acceleration=50.0
  ),
  "angular": lambda t: trajectory.angular_jerk_ramp(
    t, pose0=POSE, axis=[0.3, 1, -0.2], pivot=[0.1, 0.0, 0.35], jerk=2500.0, max_acceleration=1000.0
  ),
}


@pytest.mark.parametrize("name", list(TRAJECTORIES))
def test_trajectory_derivatives_match_finite_differences(name):
  traj = TRAJECTORIES[name]
  h = 1e-6
  t = np.array([0.01, 0.03, 0.2, 0.35, 0.6])  # both sides of each profile's breakpoints
  now = traj(t)
  fd_v = (traj(t + h).position - traj(t - h).position) / (2 * h)
  fd_a = (traj(t + h).linear_velocity - traj(t - h).linear_velocity) / (2 * h)
  fd_alpha = (traj(t + h).angular_velocity - traj(t - h).angular_velocity) / (2 * h)
  scale_v = 1 + np.abs(now.linear_velocity).max()
  np.testing.assert_allclose(now.linear_velocity, fd_v, atol=1e-6 * scale_v)
  np.testing.assert_allclose(now.linear_acceleration, fd_a, atol=1e-5 * (1 + np.abs(fd_a).max()))
  np.testing.assert_allclose(now.angular_velocity, _angular_velocity_fd(traj, t), atol=1e-5 * scale_v)
  np.testing.assert_allclose(now.angular_acceleration, fd_alpha, atol=1e-4 * (1 + np.abs(fd_alpha).max()))
  start = traj(0.0)
  np.testing.assert_allclose(start.pose[0], POSE, atol=1e-12)
  np.testing.assert_allclose(start.linear_velocity, 0.0, atol=1e-12)


def test_profiles_reach_their_caps():
  s, v, a = trajectory.jerk_profile(np.array([0.05, 0.2]), 1000.0, 50.0)
  np.testing.assert_allclose(a, [50.0, 50.0])
  np.testing.assert_allclose(s[0], 1000 * 0.05**3 / 6)
  theta, theta_dot, _ = trajectory.spin_profile(np.array([0.5, 2.0]), 3.0, np.pi, 0.0)
  np.testing.assert_allclose(theta, [1.5, np.pi])
  np.testing.assert_allclose(theta_dot, [3.0, 0.0])
  # The rotation keeps the pivot's distance and carries the orientation with it.
  end = TRAJECTORIES["rotation"](10.0)
  pivot = np.array([0.13, -0.03, 0.26])
  np.testing.assert_allclose(np.linalg.norm(end.position - pivot), np.linalg.norm(POSE[:3] - pivot))
  angle = np.linalg.norm(rotations.to_rotvec(rotations.mul(end.quat, rotations.conj(TILTED))))
  np.testing.assert_allclose(angle, np.pi, atol=1e-9)


def test_vectorized_over_worlds():
  axes = np.eye(3)
  out = trajectory.angular_jerk_ramp(
    np.array([0.1, 0.2, 0.3]), pose0=POSE, axis=axes, pivot=POSE[:3], jerk=2500.0, max_acceleration=1000.0
  )
  assert out.position.shape == (3, 3) and out.quat.shape == (3, 4)
  for w in range(3):
    single = trajectory.angular_jerk_ramp(
      0.1 * (w + 1), pose0=POSE, axis=axes[w], pivot=POSE[:3], jerk=2500.0, max_acceleration=1000.0
    )
    np.testing.assert_allclose(out.quat[w], single.quat[0])
  with pytest.raises(InputError):
    trajectory.linear_jerk_ramp(0.0, pose0=POSE, direction=[0, 0, 0], jerk=1.0, max_acceleration=1.0)


def _hand(box: bool, gravity: bool = False):
  spec = mujoco.MjSpec.from_string(f"<mujoco>{OPTION}<worldbody/></mujoco>")
  if not gravity:
    spec.option.gravity = [0, 0, 0]
  handles = attach.attach_hand(spec, pose_world=POSE, platform=None, prefix="h/")
  if box:
    centre = POSE[:3] + rotations.rotate(TILTED, [0, 0, handles.geometry.pad_centre_z])
    body = spec.worldbody.add_body(name="box", pos=centre, quat=TILTED)
    body.add_freejoint()
    body.add_geom(
      name="box", type=mujoco.mjtGeom.mjGEOM_BOX, size=[BOX_HALF] * 3, mass=BOX_MASS,
      friction=[0.7, 0.005, 0.0001], solref=[0.005, 1],
    )
  model = spec.compile()
  return model, mujoco.MjData(model), handles.ids(model)


def test_feed_forward_is_the_rigid_body_dynamics():
  # Continuous-time check under Euler on a hand with its fingers welded (joints deleted) at an
  # asymmetric opening, so the centre of mass is off-axis: with zero tracking error the commanded
  # wrench must produce exactly the target's accelerations, centripetal and gyroscopic terms included.
  spec = mujoco.MjSpec.from_string("<mujoco><option integrator='Euler'/><worldbody/></mujoco>")
  attach.attach_hand(spec, pose_world=POSE, platform=None, prefix="h/")
  for name, x in (("left_finger", 0.031), ("right_finger", -0.017)):
    spec.delete(spec.actuator(f"h/{name}_motor"))
    spec.delete(spec.equality(f"h/{name}_lock"))
    spec.delete(spec.joint(f"h/{name}_joint"))
    spec.body(f"h/{name}").pos[0] = x
  model = spec.compile()
  data = mujoco.MjData(model)
  bodies = [model.body(f"h/{n}").id for n in ("hand", "left_finger", "right_finger")]
  omega_world = np.array([4.0, -7.0, 9.0])
  mujoco.mj_kinematics(model, data)
  rot = data.xmat[bodies[0]].reshape(3, 3)
  data.qvel[:3] = [0.3, 0.1, -0.2]
  data.qvel[3:6] = rot.T @ omega_world
  inertia = control.composite_inertia(
    model.body_mass[bodies], model.body_inertia[bodies], data.xipos[bodies][None],
    data.ximat[bodies].reshape(1, -1, 3, 3), data.qpos[None, :3],
  )
  velocity = np.concatenate([data.qvel[:3], omega_world])[None]
  goal = target.HandTarget(
    position=POSE[None, :3], quat=POSE[None, 3:], linear_velocity=velocity[:, :3],
    angular_velocity=velocity[:, 3:], linear_acceleration=np.array([[1.0, -2.0, 3.0]]),
    angular_acceleration=np.array([[30.0, 20.0, -10.0]]),
  )
  data.ctrl[:] = control.hand_control(data.qpos[None, :7], velocity, goal, control.HandGains(), inertia=inertia)[0]
  mujoco.mj_forward(model, data)
  np.testing.assert_allclose(data.qacc[:3], goal.linear_acceleration[0], atol=1e-9)
  np.testing.assert_allclose(rot @ data.qacc[3:6], goal.angular_acceleration[0], atol=1e-8)
  # Without the velocity-product terms the same command misses by a measurable amount.
  still = dataclasses.replace(inertia, com_offset=inertia.com_offset * 0)
  data.ctrl[:] = control.hand_control(data.qpos[None, :7], velocity, goal, control.HandGains(), inertia=still)[0]
  mujoco.mj_forward(model, data)
  assert np.abs(data.qacc[:3] - goal.linear_acceleration[0]).max() > 0.1


def _track(traj, *, box: bool, duration: float, gravity: bool = False):
  """Max tracking errors (position [m], angle [rad]) after SETTLE while the box is gripped."""
  model, data, ids = _hand(box=box, gravity=gravity)
  gains = control.HandGains()
  box_geom = model.geom("box").id if box else -1
  errors = []
  for step in range(int(round((SETTLE + duration) / model.opt.timestep))):
    moving = data.time >= SETTLE
    if moving and not data.eq_active[ids.finger_locks].all():
      control.freeze_fingers(model, data, ids)  # the paper freezes the fingers after pickup
    goal = trajectory.discrete_target(lambda t: traj(t - SETTLE), data.time, model.opt.timestep)
    control.apply_hand_control(model, data, ids, goal, gains)
    data.ctrl[ids.finger_actuators] = SQUEEZE if box else 0.0
    mujoco.mj_step(model, data)
    gripped = not box or np.isin(data.contact.geom[: data.ncon], [box_geom]).any()
    if moving and not gripped:
      break
    pose, _ = control.hand_state(model, data, ids)
    position_error, angle_error = control.tracking_error(pose, traj(np.array([data.time - SETTLE])))
    if moving:
      errors.append((position_error[0], angle_error[0]))
  errors = np.array(errors)
  return errors[:, 0].max(), errors[:, 1].max(), data.time - SETTLE


@pytest.mark.parametrize("box", [False, True])
def test_holds_pose_under_gravity(box):
  p, r, _ = _track(lambda t: target.hold(POSE), box=box, duration=1.0, gravity=True)
  assert p < 1e-4 and r < 1e-3


def test_tracks_rotation_about_off_centre_axis():
  # Paper: 3 rad/s about a world axis through the object's centre of mass (here 4.6 cm off).
  p, r, _ = _track(TRAJECTORIES["rotation"], box=True, duration=1.1)
  assert p < POSITION_BOUND and r < ANGLE_BOUND


def test_tracks_linear_jerk_ramp_to_50():
  p, r, elapsed = _track(TRAJECTORIES["linear"], box=True, duration=0.1)  # 50 m/s² from t = 0.05 s
  assert elapsed == pytest.approx(0.1, abs=2e-3)  # the box stayed gripped
  assert p < POSITION_BOUND and r < ANGLE_BOUND


def test_tracks_angular_jerk_ramp_to_1000():
  p, r, _ = _track(TRAJECTORIES["angular"], box=False, duration=0.45)  # 1000 rad/s² from 0.4 s
  assert p < 1e-5 and r < 1e-4  # the free hand follows to round-off: exact feed-forward
  # With the box gripped: until it slips out (the test's failure event, about 0.2 s here).
  p, r, _ = _track(TRAJECTORIES["angular"], box=True, duration=0.45)
  assert p < POSITION_BOUND and r < ANGLE_BOUND


def _hold_errors(gains: control.HandGains, timestep: float, steps: int = 200) -> np.ndarray:
  """Position errors [m] per step of the free hand started 1 mm off a held pose."""
  model, data, ids = _hand(box=False)
  model.opt.timestep = timestep
  data.qpos[ids.free_qpos] += 1e-3
  errors = []
  for _ in range(steps):
    control.apply_hand_control(model, data, ids, target.hold(POSE), gains)
    mujoco.mj_step(model, data)
    pose, _ = control.hand_state(model, data, ids)
    errors.append(control.tracking_error(pose, target.hold(POSE))[0][0])
  return np.array(errors)


def test_gains_for_a_longer_step_keep_the_explicit_loop_stable():
  assert control.HandGains.for_timestep(1e-3) == control.HandGains()
  assert control.HandGains.for_timestep(5e-4) == control.HandGains()
  slower = control.HandGains.for_timestep(2e-3)
  assert slower.linear_frequency == slower.angular_frequency == pytest.approx(250.0)
  # At 2 ms the defaults' ω·h = 1 blows the 1 mm offset up (MuJoCo then resets the state);
  # the lowered gains pull it in.
  assert _hold_errors(control.HandGains(), 2e-3).max() > 0.01
  settled = _hold_errors(slower, 2e-3)
  assert settled.max() <= 1.001e-3 and settled[-1] < 1e-9
  with pytest.raises(InputError):
    control.HandGains.for_timestep(0.0)
