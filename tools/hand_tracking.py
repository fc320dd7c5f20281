"""Prints the hand controller's tracking errors over the protocol's 16 directions (MuJoCo C, CPU).

For each test motion (3 rad/s rotation about an axis 4.6 cm off the hand, 1000 m/s³ linear ramp
to 50 m/s², 2500 rad/s³ angular ramp to 1000 rad/s² about the pad centre) and each direction,
a 0.2 kg rigid box is squeezed at 20 N per finger, the fingers are frozen, and the maximum
position / orientation error of the hand is recorded while the box stays gripped.
Run: PYTHONPATH=. python tools/hand_tracking.py [--gains 500]
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

from mjdefgrasp.hand import attach, control, rotations, trajectory

OPTION = (
  '<option integrator="discrete" solver="CG" cone="elliptic" impratio="10" tolerance="1e-6"'
  ' iterations="1000" timestep="0.001"><flag multiccd="enable"/></option>'
)
TILTED = rotations.normalize(np.array([0.9, 0.2, -0.3, 0.1]))
POSE = np.array([0.1, -0.05, 0.3, *TILTED])
SETTLE = 0.3  # [s]
SQUEEZE = 20.0  # [N] per finger


def directions() -> np.ndarray:
  """PROTOCOL.md's 16 directions: polar 30° (4), 90° (8), 150° (4), azimuth ascending."""
  out = []
  for polar, count in ((30, 4), (90, 8), (150, 4)):
    for k in range(count):
      t, p = np.radians(polar), 2 * np.pi * k / count
      out.append([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)])
  return np.array(out)


def run(traj, duration: float, gains: control.HandGains, box: bool):
  spec = mujoco.MjSpec.from_string(f"<mujoco>{OPTION}<worldbody/></mujoco>")
  spec.option.gravity = [0, 0, 0]
  handles = attach.attach_hand(spec, pose_world=POSE, platform=None, prefix="h/")
  if box:
    body = spec.worldbody.add_body(name="box", pos=POSE[:3] + rotations.rotate(TILTED, [0, 0, 0.101]), quat=TILTED)
    body.add_freejoint()
    body.add_geom(name="box", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.02] * 3, mass=0.2, friction=[0.7, 0.005, 0.0001], solref=[0.005, 1])
  model = spec.compile()
  data = mujoco.MjData(model)
  ids = handles.ids(model)
  box_geom = model.geom("box").id if box else -1
  worst, held = np.zeros(2), duration
  for _ in range(int(round((SETTLE + duration) / model.opt.timestep))):
    moving = data.time >= SETTLE
    if moving and not data.eq_active[ids.finger_locks].all():
      control.freeze_fingers(model, data, ids)
    goal = trajectory.discrete_target(lambda t: traj(t - SETTLE), data.time, model.opt.timestep)
    control.apply_hand_control(model, data, ids, goal, gains)
    data.ctrl[ids.finger_actuators] = SQUEEZE if box else 0.0
    mujoco.mj_step(model, data)
    if moving and box and not np.isin(data.contact.geom[: data.ncon], [box_geom]).any():
      held = data.time - SETTLE
      break
    pose, _ = control.hand_state(model, data, ids)
    if moving:
      worst = np.maximum(worst, np.ravel(control.tracking_error(pose, traj(np.array([data.time - SETTLE])))))
  return worst, held


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--gains", type=float, default=control.HandGains().linear_frequency)
  parser.add_argument("--free-hand", action="store_true", help="no box")
  args = parser.parse_args()
  gains = control.HandGains(linear_frequency=args.gains, angular_frequency=args.gains)
  pad_centre = POSE[:3] + rotations.rotate(TILTED, [0, 0, 0.101])
  tests = {
    "rotation 3 rad/s": (lambda d: lambda t: trajectory.rotate_about_axis(
      t, pose0=POSE, axis=d, pivot=pad_centre + [0.03, 0.02, -0.04], angular_speed=3.0, max_angle=np.pi), 1.1),
    "linear 50 m/s^2": (lambda d: lambda t: trajectory.linear_jerk_ramp(
      t, pose0=POSE, direction=d, jerk=1000.0, max_acceleration=50.0), 0.1),
    "angular 1000 rad/s^2": (lambda d: lambda t: trajectory.angular_jerk_ramp(
      t, pose0=POSE, axis=d, pivot=pad_centre, jerk=2500.0, max_acceleration=1000.0), 0.45),
  }
  for name, (make, duration) in tests.items():
    start = time.perf_counter()
    results = [run(make(d), duration, gains, box=not args.free_hand) for d in directions()]
    errors = np.array([r[0] for r in results])
    held = np.array([r[1] for r in results])
    print(
      f"{name:22s} max error {errors[:, 0].max() * 1e3:.3f} mm, {errors[:, 1].max():.4f} rad; "
      f"box held {held.min():.3f}-{held.max():.3f} s of {duration} s "
      f"({time.perf_counter() - start:.1f} s wall)"
    )


if __name__ == "__main__":
  main()
