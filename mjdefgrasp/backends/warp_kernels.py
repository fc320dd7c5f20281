"""Warp kernels of the batched grasp backend: per-world controllers, contact sensing, phase events.

Each kernel is the device port of a pure NumPy function the MuJoCo C backend uses, with the same
semantics per world (tests/test_backend_warp_kernels.py checks them against the NumPy versions):

* `squeeze_kernel` ↔ `mjdefgrasp.protocol.squeeze.squeeze_step`
* `hand_control_kernel` ↔ `mjdefgrasp.hand.control.hand_control` with `composite_inertia`
* `finger_contacts_kernel` ↔ `mjdefgrasp.hand.sensing.contacts_per_finger` (forces, counts, point sums)
* `pickup_events_kernel` ↔ the per-step checks of `mujoco_c._simulate_pickup`
* `direction_state_kernel`, `node_spread_kernel`, `object_spread_kernel`, `direction_events_kernel`
  ↔ `mujoco_c.check_state`, `mujoco_c.torn_apart` and the loss clocks of `mujoco_c.run_direction`

Times are NaN where the C backend uses NaN ("not yet"). Everything is float32 (MuJoCo Warp's
`float`); quaternions are stored as vec4 (w, x, y, z), MuJoCo's order, not Warp's wp.quat.
"""

from __future__ import annotations

import warp as wp
from mujoco_warp._src.support import contact_force_fn
from mujoco_warp._src.types import vec5

# World phases of the batch state machine.
WORLD_SQUEEZE = 0
WORLD_PICKUP = 1
WORLD_DONE = 2

# Status codes written by the kernels (mapped to GraspStatus on the host).
STATUS_OK = 0
STATUS_NO_CONTACT = 1
STATUS_INITIAL_COLLISION = 2
STATUS_SQUEEZE_TIMEOUT = 3
STATUS_DROPPED_CONTACT_LOST = 4
STATUS_DROPPED_ON_PLATFORM = 5
STATUS_SIM_FAILED = 6

# Squeeze controller phases (mjdefgrasp.protocol.squeeze.SqueezePhase).
SQUEEZE_CLOSING = 0
SQUEEZE_SQUEEZING = 1
SQUEEZE_CONVERGED = 2

# Divergence codes.
DIVERGED_NONE = 0
DIVERGED_NONFINITE = 1
DIVERGED_SPEED = 2
DIVERGED_SPREAD = 3
DIVERGED_TORN = 4  # a dynamic-test direction: object nodes spread from their centroid

# The C backend's "finger fully closed" threshold on the finger joint [m].
FINGER_CLOSED = 1e-4
_SMALL_ANGLE = 1e-12  # as in mjdefgrasp.hand.rotations


@wp.struct
class SqueezeParams:
  """SqueezeConfig as a device struct; alpha is the force filter's per-step gain [-]."""

  timestep: float
  alpha: float
  closing_speed: float
  speed_gain: float
  contact_force: float
  force_ramp_time: float
  integral_gain: float
  tolerance: float
  settle_window: float
  max_finger_force: float


@wp.struct
class PickupParams:
  """PickupConfig, the squeeze time bounds and the finger-closed threshold, as a device struct."""

  close_timeout: float
  squeeze_timeout: float
  platform_speed: float
  platform_drop: float
  lowering_time: float
  hold_time: float
  contact_loss_grace: float
  reference_rule: int
  reference_steps: int
  finger_closed: float


@wp.func
def _surface_separation(
  qpos: wp.array2d(dtype=float),
  qvel: wp.array2d(dtype=float),
  finger_qpos: wp.vec2i,
  finger_dof: wp.vec2i,
  finger_depth: wp.array2d(dtype=float),
  timestep: float,
  w: int,
) -> float:
  """mjdefgrasp.protocol.squeeze.surface_separation of world w [m]."""
  total = float(0.0)
  for f in range(2):
    total += qpos[w, finger_qpos[f]] - timestep * qvel[w, finger_dof[f]] + finger_depth[w, f]
  return total


@wp.kernel
def squeeze_kernel(
  params: SqueezeParams,
  time: wp.array(dtype=float),
  qpos: wp.array2d(dtype=float),
  qvel: wp.array2d(dtype=float),
  finger_qpos: wp.vec2i,
  finger_dof: wp.vec2i,
  finger_force: wp.array2d(dtype=float),
  finger_count: wp.array2d(dtype=int),
  finger_depth: wp.array2d(dtype=float),
  target_force: wp.array(dtype=float),
  ramp_from: wp.array(dtype=float),
  finger_actuator: wp.vec2i,
  # state, updated in place
  phase: wp.array(dtype=int),
  contact_time: wp.array(dtype=float),
  contact_separation: wp.array(dtype=float),
  filtered_force: wp.array2d(dtype=float),
  integral: wp.array2d(dtype=float),
  within_since: wp.array(dtype=float),
  converged_time: wp.array(dtype=float),
  # out
  ctrl: wp.array2d(dtype=float),
):
  w = wp.tid()
  t = time[w]
  dt = params.timestep
  c0 = finger_count[w, 0] > 0
  c1 = finger_count[w, 1] > 0
  both = c0 and c1
  set_point = 0.5 * target_force[w]

  f0 = filtered_force[w, 0] + params.alpha * (finger_force[w, 0] - filtered_force[w, 0])
  f1 = filtered_force[w, 1] + params.alpha * (finger_force[w, 1] - filtered_force[w, 1])
  filtered_force[w, 0] = f0
  filtered_force[w, 1] = f1

  ph = phase[w]
  if ph == SQUEEZE_CLOSING and both:
    contact_time[w] = t
    contact_separation[w] = _surface_separation(qpos, qvel, finger_qpos, finger_dof, finger_depth, dt, w)
    ph = SQUEEZE_SQUEEZING

  ramp = float(0.0)
  ct = contact_time[w]
  if not wp.isnan(ct):
    ramp = wp.clamp((t - ct) / params.force_ramp_time, 0.0, 1.0)
  command = ramp_from[w] + (set_point - ramp_from[w]) * ramp
  active = ph != SQUEEZE_CLOSING
  limit = 0.5 * set_point
  within = bool(active and ramp >= 1.0 and both)
  for f in range(2):
    in_contact = bool(c1)
    filt = float(f1)
    if f == 0:
      in_contact = c0
      filt = f0
    value = float(0.0)
    if active:
      acc = integral[w, f] + params.integral_gain * (command - filt) * dt
      acc = wp.clamp(acc, -limit, limit)
      integral[w, f] = acc
      value = wp.clamp(command + acc, 0.0, params.max_finger_force)
    else:
      integral[w, f] = 0.0
      if in_contact:
        value = params.contact_force
      else:
        speed = -qvel[w, finger_dof[f]]
        value = wp.clamp(params.speed_gain * (params.closing_speed - speed), 0.0, params.max_finger_force)
    ctrl[w, finger_actuator[f]] = value
    if wp.abs(filt - set_point) > params.tolerance * set_point:
      within = False

  ws = within_since[w]
  if within:
    if wp.isnan(ws):
      ws = t
  else:
    ws = wp.nan
  within_since[w] = ws
  if within and (t - ws >= params.settle_window) and ph == SQUEEZE_SQUEEZING:
    converged_time[w] = t
    ph = SQUEEZE_CONVERGED
  phase[w] = ph


@wp.func
def quat_mul(a: wp.vec4, b: wp.vec4) -> wp.vec4:
  """Hamilton product of (w, x, y, z) quaternions."""
  return wp.vec4(
    a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
    a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
    a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
    a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
  )


@wp.func
def quat_to_rotvec(q: wp.vec4) -> wp.vec3:
  """Rotation vector of a quaternion, the shorter way round (|v| ≤ π)."""
  q = wp.normalize(q)
  if q[0] < 0.0:
    q = -q
  xyz = wp.vec3(q[1], q[2], q[3])
  s = wp.length(xyz)
  scale = float(2.0)
  if s > _SMALL_ANGLE:
    scale = 2.0 * wp.atan2(s, q[0]) / s
  return scale * xyz


@wp.func
def quat_to_matrix(q: wp.vec4) -> wp.mat33:
  q = wp.normalize(q)
  w, x, y, z = q[0], q[1], q[2], q[3]
  return wp.mat33(
    1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
    2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
    2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y),
  )


@wp.kernel
def hand_control_kernel(
  qpos: wp.array2d(dtype=float),
  qvel: wp.array2d(dtype=float),
  xipos: wp.array2d(dtype=wp.vec3),
  ximat: wp.array2d(dtype=wp.mat33),
  free_qpos: int,
  free_dof: int,
  bodies: wp.array(dtype=int),
  body_mass: wp.array(dtype=float),
  body_inertia: wp.array(dtype=wp.vec3),
  kp_lin: float,
  kd_lin: float,
  kp_ang: float,
  kd_ang: float,
  target_pos: wp.array(dtype=wp.vec3),
  target_quat: wp.array(dtype=wp.vec4),
  target_linvel: wp.array(dtype=wp.vec3),
  target_angvel: wp.array(dtype=wp.vec3),
  target_linacc: wp.array(dtype=wp.vec3),
  target_angacc: wp.array(dtype=wp.vec3),
  hand_actuators: wp.array(dtype=int),
  ctrl: wp.array2d(dtype=float),
):
  """Computed-torque PD + rigid-body feed-forward of the hand (see hand.control.hand_control)."""
  w = wp.tid()
  position = wp.vec3(qpos[w, free_qpos], qpos[w, free_qpos + 1], qpos[w, free_qpos + 2])
  quat = wp.vec4(qpos[w, free_qpos + 3], qpos[w, free_qpos + 4], qpos[w, free_qpos + 5], qpos[w, free_qpos + 6])
  v = wp.vec3(qvel[w, free_dof], qvel[w, free_dof + 1], qvel[w, free_dof + 2])
  omega_local = wp.vec3(qvel[w, free_dof + 3], qvel[w, free_dof + 4], qvel[w, free_dof + 5])
  omega = quat_to_matrix(quat) * omega_local  # the free joint's angular velocity is in the body frame

  mass = float(0.0)
  weighted = wp.vec3(0.0)
  for i in range(bodies.shape[0]):
    mass += body_mass[i]
    weighted += body_mass[i] * xipos[w, bodies[i]]
  com = weighted / mass
  inertia = wp.mat33(0.0)
  for i in range(bodies.shape[0]):
    r = ximat[w, bodies[i]]
    principal = body_inertia[i]
    rel = xipos[w, bodies[i]] - com
    inertia += r * wp.diag(principal) * wp.transpose(r)
    inertia += body_mass[i] * (wp.dot(rel, rel) * wp.identity(3, dtype=float) - wp.outer(rel, rel))
  c = com - position

  tq = target_quat[w]
  conj = wp.vec4(quat[0], -quat[1], -quat[2], -quat[3])
  rot_error = quat_to_rotvec(quat_mul(tq, conj))
  acc = target_linacc[w] + kp_lin * (target_pos[w] - position) + kd_lin * (target_linvel[w] - v)
  alpha = target_angacc[w] + kp_ang * rot_error + kd_ang * (target_angvel[w] - omega)
  force = mass * (acc + wp.cross(alpha, c) + wp.cross(omega, wp.cross(omega, c)))
  torque = wp.cross(c, force) + inertia * alpha + wp.cross(omega, inertia * omega)
  for k in range(3):
    ctrl[w, hand_actuators[k]] = force[k]
    ctrl[w, hand_actuators[3 + k]] = torque[k]


@wp.kernel
def platform_kernel(
  params: PickupParams,
  time: wp.array(dtype=float),
  world_phase: wp.array(dtype=int),
  pickup_start: wp.array(dtype=float),
  platform_actuator: int,
  ctrl: wp.array2d(dtype=float),
):
  """Platform set point: 0 until pickup, then lowered at constant speed down to platform_drop."""
  w = wp.tid()
  target = float(0.0)
  if world_phase[w] != WORLD_SQUEEZE and not wp.isnan(pickup_start[w]):
    target = -wp.min(params.platform_speed * (time[w] - pickup_start[w]), params.platform_drop)
  ctrl[w, platform_actuator] = target


@wp.kernel
def clear_contacts_kernel(
  finger_force: wp.array2d(dtype=float),
  finger_count: wp.array2d(dtype=int),
  finger_point_sum: wp.array2d(dtype=wp.vec3),
  finger_depth: wp.array2d(dtype=float),
  on_platform: wp.array(dtype=int),
):
  w = wp.tid()
  for f in range(2):
    finger_force[w, f] = 0.0
    finger_count[w, f] = 0
    finger_point_sum[w, f] = wp.vec3(0.0)
    finger_depth[w, f] = 0.0
  on_platform[w] = 0


@wp.func
def _is_finger(geom: int, finger_geoms: wp.array2d(dtype=int), f: int) -> bool:
  for k in range(finger_geoms.shape[1]):
    if finger_geoms[f, k] == geom:
      return True
  return False


@wp.kernel
def degenerate_contacts_kernel(
  nacon: wp.array(dtype=int),
  naconmax: int,
  contact_dist: wp.array(dtype=float),
  contact_pos: wp.array(dtype=wp.vec3),
  contact_frame: wp.array(dtype=wp.mat33),
  contact_worldid: wp.array(dtype=int),
  constraint_bit: int,
  # in/out
  contact_type: wp.array(dtype=int),
  degenerate: wp.array(dtype=int),
):
  """One thread per contact slot: a constraint contact without a finite distance, point and unit
  normal loses its constraint bit (MuJoCo Warp then builds no rows for it) and is counted for its
  world. Such a contact would turn every constraint force of its world non-finite."""
  c = wp.tid()
  if c >= wp.min(nacon[0], naconmax):
    return
  kind = contact_type[c]
  if (kind & constraint_bit) == 0:
    return
  frame = contact_frame[c]
  normal = wp.vec3(frame[0, 0], frame[0, 1], frame[0, 2])
  if wp.isfinite(contact_dist[c]) and wp.isfinite(contact_pos[c]) and wp.isfinite(frame) and wp.length(normal) > 0.5:
    return
  contact_type[c] = kind - constraint_bit
  wp.atomic_add(degenerate, contact_worldid[c], 1)


@wp.kernel
def finger_contacts_kernel(
  opt_cone: int,
  nacon: wp.array(dtype=int),
  naconmax: int,
  contact_geom: wp.array(dtype=wp.vec2i),
  contact_flex: wp.array(dtype=wp.vec2i),
  contact_pos: wp.array(dtype=wp.vec3),
  contact_dist: wp.array(dtype=float),
  contact_frame: wp.array(dtype=wp.mat33),
  contact_friction: wp.array(dtype=vec5),
  contact_dim: wp.array(dtype=int),
  contact_efc_address: wp.array2d(dtype=int),
  contact_adhesion: wp.array(dtype=float),
  contact_worldid: wp.array(dtype=int),
  contact_type: wp.array(dtype=int),
  constraint_bit: int,
  efc_force: wp.array2d(dtype=float),
  njmax: int,
  xmat: wp.array2d(dtype=wp.mat33),
  hand_body: int,
  finger_geoms: wp.array2d(dtype=int),
  object_flex: int,
  platform_geom: int,
  # out (zeroed by clear_contacts_kernel)
  finger_force: wp.array2d(dtype=float),
  finger_count: wp.array2d(dtype=int),
  finger_point_sum: wp.array2d(dtype=wp.vec3),
  finger_depth: wp.array2d(dtype=float),
  on_platform: wp.array(dtype=int),
):
  """One thread per contact slot: closing-axis force, count, point sum and deepest contact depth
  per (world, finger)."""
  c = wp.tid()
  if c >= wp.min(nacon[0], naconmax):
    return
  w = contact_worldid[c]
  geom = contact_geom[c]
  flex = contact_flex[c]
  if geom[0] == platform_geom or geom[1] == platform_geom:
    on_platform[w] = 1
  if (contact_type[c] & constraint_bit) == 0:  # no force, and its point may not be finite
    return
  on_object0 = flex[0] == object_flex
  on_object1 = flex[1] == object_flex
  if not (on_object0 or on_object1):
    return
  x_axis = wp.vec3(xmat[w, hand_body][0, 0], xmat[w, hand_body][1, 0], xmat[w, hand_body][2, 0])
  for f in range(2):
    as_first = _is_finger(geom[0], finger_geoms, f) and on_object1
    as_second = _is_finger(geom[1], finger_geoms, f) and on_object0
    if as_first or as_second:
      sign = float(1.0)
      if as_second:
        sign = -1.0
      local = contact_force_fn(
        opt_cone, contact_frame, contact_friction, contact_dim, contact_efc_address, contact_adhesion,
        efc_force, njmax, nacon, w, c, False,
      )
      # contact frame rows: normal, tangent, tangent → world force = frameᵀ f
      world_force = wp.transpose(contact_frame[c]) * wp.vec3(local[0], local[1], local[2])
      closing = wp.vec3(x_axis)
      if f == 0:
        closing = -x_axis
      wp.atomic_add(finger_force, w, f, sign * wp.dot(world_force, closing))
      wp.atomic_add(finger_count, w, f, 1)
      wp.atomic_add(finger_point_sum, w, f, contact_pos[c])
      wp.atomic_max(finger_depth, w, f, -contact_dist[c])


@wp.kernel
def clear_divergence_kernel(
  nonfinite: wp.array(dtype=int), speed: wp.array(dtype=float), spread: wp.array(dtype=float)
):
  w = wp.tid()
  nonfinite[w] = 0
  speed[w] = 0.0
  spread[w] = 0.0


@wp.kernel
def divergence_kernel(
  qpos: wp.array2d(dtype=float),
  qvel: wp.array2d(dtype=float),
  flexvert_xpos: wp.array2d(dtype=wp.vec3),
  hand_origin: wp.array(dtype=wp.vec3),
  check_flex: int,
  nonfinite: wp.array(dtype=int),
  speed: wp.array(dtype=float),
  spread: wp.array(dtype=float),
):
  """One thread per (world, index): non-finite qpos/qvel, largest |qvel|, largest node distance."""
  w, i = wp.tid()
  if i < qpos.shape[1]:
    if not wp.isfinite(qpos[w, i]):
      nonfinite[w] = 1
  if i < qvel.shape[1]:
    value = qvel[w, i]
    if not wp.isfinite(value):
      nonfinite[w] = 1
    elif check_flex != 0:
      wp.atomic_max(speed, w, wp.abs(value))
  if check_flex != 0 and i < flexvert_xpos.shape[1]:
    distance = wp.length(flexvert_xpos[w, i] - hand_origin[w])
    if wp.isfinite(distance):
      wp.atomic_max(spread, w, distance)


@wp.kernel
def pickup_events_kernel(
  params: PickupParams,
  time: wp.array(dtype=float),
  qpos: wp.array2d(dtype=float),
  finger_qpos: wp.vec2i,
  finger_count: wp.array2d(dtype=int),
  on_platform: wp.array(dtype=int),
  squeeze_phase: wp.array(dtype=int),
  contact_time: wp.array(dtype=float),
  checked: int,
  nonfinite: wp.array(dtype=int),
  speed: wp.array(dtype=float),
  spread: wp.array(dtype=float),
  max_speed: float,
  max_spread: float,
  # state, updated in place
  world_phase: wp.array(dtype=int),
  status: wp.array(dtype=int),
  diverged: wp.array(dtype=int),
  pickup_start: wp.array(dtype=float),
  lost_since: wp.array2d(dtype=float),
  steps_off: wp.array(dtype=int),
  lift_captured: wp.array(dtype=int),
  end_time: wp.array(dtype=float),
  lifted: wp.array(dtype=int),
  held: wp.array(dtype=int),
  # capture requests for this step (consumed by the capture kernels right after)
  capture_force: wp.array(dtype=int),
  capture_lift: wp.array(dtype=int),
  capture_end: wp.array(dtype=int),
):
  """The checks the C backend makes after each step, per world, in the same order."""
  w = wp.tid()
  capture_force[w] = 0
  capture_lift[w] = 0
  capture_end[w] = 0
  ph = world_phase[w]
  if ph == WORLD_DONE:
    return
  t = time[w]
  if checked != 0:
    code = DIVERGED_NONE
    if nonfinite[w] != 0:
      code = DIVERGED_NONFINITE
    elif speed[w] > max_speed:
      code = DIVERGED_SPEED
    elif spread[w] > max_spread:
      code = DIVERGED_SPREAD
    if code != DIVERGED_NONE:
      diverged[w] = code
      status[w] = STATUS_SIM_FAILED
      world_phase[w] = WORLD_DONE
      end_time[w] = t
      return
  c0 = finger_count[w, 0] > 0
  c1 = finger_count[w, 1] > 0

  if ph == WORLD_SQUEEZE:
    sp = squeeze_phase[w]
    if sp == SQUEEZE_CONVERGED:
      capture_force[w] = 1
      pickup_start[w] = t
      world_phase[w] = WORLD_PICKUP
    elif sp == SQUEEZE_CLOSING:
      closed0 = qpos[w, finger_qpos[0]] <= params.finger_closed and not c0
      closed1 = qpos[w, finger_qpos[1]] <= params.finger_closed and not c1
      if t > params.close_timeout or closed0 or closed1:
        status[w] = STATUS_NO_CONTACT
        world_phase[w] = WORLD_DONE
        end_time[w] = t
    elif t - contact_time[w] > params.squeeze_timeout:
      status[w] = STATUS_SQUEEZE_TIMEOUT
      world_phase[w] = WORLD_DONE
      end_time[w] = t
    return

  # pickup
  lost = bool(False)
  for f in range(2):
    touching = bool(c1)
    if f == 0:
      touching = c0
    if touching:
      lost_since[w, f] = wp.nan
    elif wp.isnan(lost_since[w, f]):
      lost_since[w, f] = t
    if t - lost_since[w, f] > params.contact_loss_grace:  # False while NaN
      lost = True
  if lost:
    status[w] = STATUS_DROPPED_CONTACT_LOST
    world_phase[w] = WORLD_DONE
    end_time[w] = t
    return
  if on_platform[w] == 0:
    steps_off[w] = steps_off[w] + 1
  else:
    steps_off[w] = 0
  t0 = pickup_start[w]
  if lift_captured[w] == 0 and t >= t0 + params.lowering_time:
    capture_lift[w] = 1
    lift_captured[w] = 1
  finish = bool(t >= t0 + params.lowering_time + params.hold_time)
  if params.reference_rule != 0 and steps_off[w] >= params.reference_steps:
    finish = True
  if finish:
    up = on_platform[w] == 0
    lifted[w] = int(up)
    held[w] = int(up and c0 and c1)
    if not up:
      status[w] = STATUS_DROPPED_ON_PLATFORM
    capture_end[w] = 1
    world_phase[w] = WORLD_DONE
    end_time[w] = t


@wp.kernel
def capture_small_kernel(
  flag: wp.array(dtype=int),
  time: wp.array(dtype=float),
  qpos: wp.array2d(dtype=float),
  qvel: wp.array2d(dtype=float),
  finger_qpos: wp.vec2i,
  finger_dof: wp.vec2i,
  timestep: float,
  xmat: wp.array2d(dtype=wp.mat33),
  hand_body: int,
  site_xpos: wp.array2d(dtype=wp.vec3),
  pad_sites: wp.vec2i,
  finger_count: wp.array2d(dtype=int),
  finger_point_sum: wp.array2d(dtype=wp.vec3),
  finger_depth: wp.array2d(dtype=float),
  filtered_force: wp.array2d(dtype=float),
  # out
  out_time: wp.array(dtype=float),
  out_finger_q: wp.array2d(dtype=float),
  out_surface_separation: wp.array(dtype=float),
  out_rotation: wp.array(dtype=wp.mat33),
  out_pads: wp.array2d(dtype=wp.vec3),
  out_count: wp.array2d(dtype=int),
  out_point_sum: wp.array2d(dtype=wp.vec3),
  out_filtered: wp.array2d(dtype=float),
):
  """Copies the per-world quantities the host needs at a phase boundary, where flagged."""
  w = wp.tid()
  if flag[w] == 0:
    return
  out_time[w] = time[w]
  out_surface_separation[w] = _surface_separation(qpos, qvel, finger_qpos, finger_dof, finger_depth, timestep, w)
  out_rotation[w] = xmat[w, hand_body]
  for f in range(2):
    out_finger_q[w, f] = qpos[w, finger_qpos[f]]
    out_pads[w, f] = site_xpos[w, pad_sites[f]]
    out_count[w, f] = finger_count[w, f]
    out_point_sum[w, f] = finger_point_sum[w, f]
    out_filtered[w, f] = filtered_force[w, f]


@wp.kernel
def capture_nodes_kernel(
  flag: wp.array(dtype=int),
  flexvert_xpos: wp.array2d(dtype=wp.vec3),
  vert_start: int,
  out: wp.array2d(dtype=wp.vec3),
):
  """Copies the object's node positions of flagged worlds, one thread per (world, node)."""
  w, v = wp.tid()
  if flag[w] != 0:
    out[w, v] = flexvert_xpos[w, vert_start + v]


@wp.kernel
def capture_contact_points_kernel(
  flag: wp.array(dtype=int),
  nacon: wp.array(dtype=int),
  naconmax: int,
  contact_geom: wp.array(dtype=wp.vec2i),
  contact_flex: wp.array(dtype=wp.vec2i),
  contact_pos: wp.array(dtype=wp.vec3),
  contact_worldid: wp.array(dtype=int),
  contact_type: wp.array(dtype=int),
  constraint_bit: int,
  finger_geoms: wp.array2d(dtype=int),
  object_flex: int,
  # out (count zeroed before the one capture of each world)
  count: wp.array(dtype=int),
  points: wp.array2d(dtype=wp.vec3),
):
  """Appends each flagged world's finger–object contact points (the patch F_slip is estimated
  from); count may exceed the capacity points.shape[1], which the host reports."""
  c = wp.tid()
  if c >= wp.min(nacon[0], naconmax):
    return
  w = contact_worldid[c]
  if flag[w] == 0 or (contact_type[c] & constraint_bit) == 0:
    return
  geom = contact_geom[c]
  flex = contact_flex[c]
  for f in range(2):
    if (_is_finger(geom[0], finger_geoms, f) and flex[1] == object_flex) or (
      _is_finger(geom[1], finger_geoms, f) and flex[0] == object_flex
    ):
      slot = wp.atomic_add(count, w, 1)
      if slot < points.shape[1]:
        points[w, slot] = contact_pos[c]


@wp.kernel
def solver_tally_kernel(
  phase: wp.array(dtype=int),
  finished: int,
  solver_niter: wp.array(dtype=int),
  iterations: int,
  saturated: wp.array(dtype=int),
  iterations_run: wp.array(dtype=int),
  running_steps: wp.array(dtype=int),
  step_max: wp.array(dtype=int),
):
  """Per running world (phase != finished; pickup: WORLD_DONE, direction worlds: done flag 1):
  counts its steps, those whose solve stopped at the iteration cap, and its iterations. The step's
  largest count over every world (step_max[0]: how long the batch's solve loop ran) and over the
  running worlds only (step_max[1]: what it would have run had the finished worlds cost nothing)."""
  w = wp.tid()
  niter = solver_niter[w]
  if phase[w] != finished:
    iterations_run[w] = iterations_run[w] + niter
    running_steps[w] = running_steps[w] + 1
    if niter >= iterations:
      saturated[w] = saturated[w] + 1
    wp.atomic_max(step_max, 1, niter)
  wp.atomic_max(step_max, 0, niter)


@wp.kernel
def batch_tally_kernel(step_max: wp.array(dtype=int), batch_iterations: wp.array(dtype=int)):
  """Adds the step's largest iteration counts (all worlds, running worlds) to the batch's totals
  and clears them for the next step."""
  for k in range(2):
    batch_iterations[k] = batch_iterations[k] + step_max[k]
    step_max[k] = 0


@wp.kernel
def gather_rows_float_kernel(src: wp.array2d(dtype=float), rows: wp.array(dtype=int), dst: wp.array2d(dtype=float)):
  """dst[i] = src[rows[i]]: state forking, one thread per (destination world, column)."""
  i, j = wp.tid()
  dst[i, j] = src[rows[i], j]


@wp.kernel
def gather_rows_bool_kernel(src: wp.array2d(dtype=bool), rows: wp.array(dtype=int), dst: wp.array2d(dtype=bool)):
  i, j = wp.tid()
  dst[i, j] = src[rows[i], j]


@wp.kernel
def gather_float_kernel(src: wp.array(dtype=float), rows: wp.array(dtype=int), dst: wp.array(dtype=float)):
  i = wp.tid()
  dst[i] = src[rows[i]]


# -- dynamic tests ------------------------------------------------------------------------------
# Columns of the per-step trajectory table of a dynamic test (host float64, stored float32). All
# worlds of a test share the scalar profile x(τ) (displacement [m] or angle [rad]) at step k;
# `mjdefgrasp.hand.trajectory.discrete_target`'s differences of it are taken on the host in
# float64, so the float32 kernel never subtracts nearly equal poses.
TRAJ_X = 0  # x_k: displacement (translation) or angle (rotation)
TRAJ_V = 1  # (x_k − x_{k−1}) / h
TRAJ_A = 2  # ((x_{k+1} − x_k) − (x_k − x_{k−1})) / h²
TRAJ_COS = 3  # cos x_k
TRAJ_SIN = 4  # sin x_k
TRAJ_COS_HALF = 5  # cos(x_k / 2)
TRAJ_SIN_HALF = 6  # sin(x_k / 2)
TRAJ_V_SIN = 7  # sin Δ⁻ / h, Δ⁻ = x_k − x_{k−1}
TRAJ_V_VERS = 8  # (1 − cos Δ⁻) / h
TRAJ_A_SIN = 9  # (sin Δ⁺ − sin Δ⁻) / h², Δ⁺ = x_{k+1} − x_k
TRAJ_A_VERS = 10  # ((1 − cos Δ⁺) + (1 − cos Δ⁻)) / h²
TRAJ_REC_FIRST = 11  # reorientation: first recording slot reached after step k (as float)
TRAJ_REC_LAST = 12  # one past the last slot reached after step k (== first: none)
TRAJ_COLUMNS = 13

MOTION_TRANSLATE = 0
MOTION_ROTATE = 1


@wp.kernel
def fork_events_kernel(
  fork_offset: float,
  half_step: float,
  time: wp.array(dtype=float),
  world_phase: wp.array(dtype=int),
  pickup_start: wp.array(dtype=float),
  on_platform: wp.array(dtype=int),
  # state, updated in place
  taken: wp.array(dtype=int),
  off_platform: wp.array(dtype=int),
  # out: capture request for this step
  flag: wp.array(dtype=int),
):
  """Forks a lifting world `fork_offset` [s] after its pickup started (mujoco_c._lift's fork).

  Runs before pickup_events_kernel: a world that drops in this very step still forks here, and
  its final status (dropped) voids the fork, as in C where the drop returns before the fork.
  The half-step tolerance picks the step nearest the fork time despite float32 time.
  """
  w = wp.tid()
  flag[w] = 0
  if world_phase[w] != WORLD_PICKUP or taken[w] != 0:
    return
  if time[w] >= pickup_start[w] + fork_offset - half_step:
    taken[w] = 1
    flag[w] = 1
    if on_platform[w] == 0:
      off_platform[w] = 1


@wp.kernel
def capture_rows_kernel(flag: wp.array(dtype=int), src: wp.array2d(dtype=float), dst: wp.array2d(dtype=float)):
  """dst[w] = src[w] for flagged worlds, one thread per (world, column)."""
  w, j = wp.tid()
  if flag[w] != 0:
    dst[w, j] = src[w, j]


@wp.kernel
def capture_time_kernel(flag: wp.array(dtype=int), time: wp.array(dtype=float), out: wp.array(dtype=float)):
  w = wp.tid()
  if flag[w] != 0:
    out[w] = time[w]


@wp.kernel
def trajectory_kernel(
  motion: int,
  table: wp.array2d(dtype=float),
  step: wp.array(dtype=int),
  pose0_pos: wp.array(dtype=wp.vec3),
  pose0_quat: wp.array(dtype=wp.vec4),
  axis: wp.array(dtype=wp.vec3),
  pivot: wp.array(dtype=wp.vec3),
  # out
  target_pos: wp.array(dtype=wp.vec3),
  target_quat: wp.array(dtype=wp.vec4),
  target_linvel: wp.array(dtype=wp.vec3),
  target_angvel: wp.array(dtype=wp.vec3),
  target_linacc: wp.array(dtype=wp.vec3),
  target_angacc: wp.array(dtype=wp.vec3),
):
  """discrete_target of linear_jerk_ramp (translate) or of a rotation about (pivot, axis) (rotate).

  Rotation by x about unit axis a: r_k = R(x_k) r_0 with r_0 the start pose's origin relative to
  the pivot; with K r = a × r, R(φ) = I + sin φ K + (1 − cos φ) K², so the backward difference is
  (sin Δ⁻ K − (1 − cos Δ⁻) K²) r_k / h and the second difference follows from the table columns.
  """
  w = wp.tid()
  k = wp.min(step[0], table.shape[0] - 1)
  a = axis[w]
  if motion == MOTION_TRANSLATE:
    target_pos[w] = pose0_pos[w] + table[k, TRAJ_X] * a
    target_quat[w] = pose0_quat[w]
    target_linvel[w] = table[k, TRAJ_V] * a
    target_linacc[w] = table[k, TRAJ_A] * a
    target_angvel[w] = wp.vec3(0.0)
    target_angacc[w] = wp.vec3(0.0)
    return
  r0 = pose0_pos[w] - pivot[w]
  r = table[k, TRAJ_COS] * r0 + table[k, TRAJ_SIN] * wp.cross(a, r0) + (1.0 - table[k, TRAJ_COS]) * wp.dot(a, r0) * a
  kr = wp.cross(a, r)
  kkr = wp.cross(a, kr)
  spin = wp.vec4(table[k, TRAJ_COS_HALF], table[k, TRAJ_SIN_HALF] * a[0], table[k, TRAJ_SIN_HALF] * a[1], table[k, TRAJ_SIN_HALF] * a[2])
  q = quat_mul(spin, pose0_quat[w])
  target_pos[w] = pivot[w] + r
  target_quat[w] = q / wp.length(q)
  target_linvel[w] = table[k, TRAJ_V_SIN] * kr - table[k, TRAJ_V_VERS] * kkr
  target_linacc[w] = table[k, TRAJ_A_SIN] * kr + table[k, TRAJ_A_VERS] * kkr
  target_angvel[w] = table[k, TRAJ_V] * a
  target_angacc[w] = table[k, TRAJ_A] * a


@wp.kernel
def clear_direction_checks_kernel(
  nonfinite: wp.array(dtype=int), centre_sum: wp.array(dtype=wp.vec3), largest: wp.array(dtype=float)
):
  w = wp.tid()
  nonfinite[w] = 0
  centre_sum[w] = wp.vec3(0.0)
  largest[w] = 0.0


@wp.kernel
def direction_state_kernel(
  done: wp.array(dtype=int),
  qpos: wp.array2d(dtype=float),
  qvel: wp.array2d(dtype=float),
  flexvert_xpos: wp.array2d(dtype=wp.vec3),
  vert_start: int,
  nvert: int,
  nonfinite: wp.array(dtype=int),
  centre_sum: wp.array(dtype=wp.vec3),
):
  """One thread per (world, index), as divergence_kernel in the pickup: a non-finite qpos or qvel
  entry flags the world; the object's nodes are summed for their centroid (node_spread_kernel).

  A loop over the nodes in one thread per world would leave the card idle at a few hundred worlds
  and read each world's nodes with a stride of the whole flex between neighbouring threads.
  """
  w, i = wp.tid()
  if done[w] != 0:
    return
  if i < qpos.shape[1]:
    if not wp.isfinite(qpos[w, i]):
      nonfinite[w] = 1
  if i < qvel.shape[1]:
    if not wp.isfinite(qvel[w, i]):
      nonfinite[w] = 1
  if i < nvert:
    wp.atomic_add(centre_sum, w, flexvert_xpos[w, vert_start + i])


@wp.kernel
def node_spread_kernel(
  done: wp.array(dtype=int),
  flexvert_xpos: wp.array2d(dtype=wp.vec3),
  vert_start: int,
  nvert: int,
  centre_sum: wp.array(dtype=wp.vec3),
  largest: wp.array(dtype=float),
):
  """One thread per (world, node): the largest node distance from the nodes' centroid [m].

  A non-finite distance is left out (it fails no comparison in object_spread_kernel either), for
  direction_events_kernel's finite check to catch.
  """
  w, v = wp.tid()
  if done[w] != 0:
    return
  distance = wp.length(flexvert_xpos[w, vert_start + v] - centre_sum[w] / float(nvert))
  if wp.isfinite(distance):
    wp.atomic_max(largest, w, distance)


@wp.kernel
def direction_events_kernel(
  step: wp.array(dtype=int),
  timestep: float,
  grace: float,
  nonfinite: wp.array(dtype=int),
  finger_count: wp.array2d(dtype=int),
  # state, updated in place
  done: wp.array(dtype=int),
  diverged: wp.array(dtype=int),
  lost_since: wp.array2d(dtype=float),
  loss_time: wp.array(dtype=float),
  end_step: wp.array(dtype=int),
):
  """mujoco_c.run_direction's per-step checks, per world; times relative to the fork [s].

  nonfinite: direction_state_kernel's flag of this step's state. The relative time is
  (step + 1) h, exact, rather than float32 data.time − t0.
  """
  w = wp.tid()
  if done[w] != 0:
    return
  k = step[0]
  t = float(k + 1) * timestep
  if nonfinite[w] != 0:
    diverged[w] = 1
    done[w] = 1
    end_step[w] = k + 1
    return
  lost = bool(False)
  first = float(wp.inf)
  for f in range(2):
    if finger_count[w, f] > 0:
      lost_since[w, f] = wp.nan
    elif wp.isnan(lost_since[w, f]):
      lost_since[w, f] = t
    if not wp.isnan(lost_since[w, f]):
      first = wp.min(first, lost_since[w, f])
      if t - lost_since[w, f] > grace:
        lost = True
  if lost:
    loss_time[w] = first
    done[w] = 1
    end_step[w] = k + 1


@wp.kernel
def object_spread_kernel(
  step: wp.array(dtype=int),
  largest: wp.array(dtype=float),
  limit: float,
  lost_since: wp.array2d(dtype=float),
  # state, updated in place
  done: wp.array(dtype=int),
  diverged: wp.array(dtype=int),
  loss_time: wp.array(dtype=float),
  end_step: wp.array(dtype=int),
  spread: wp.array(dtype=float),
):
  """mujoco_c.run_direction's torn_apart check, every step, per world: the largest node distance
  from the nodes' centroid [m] (node_spread_kernel's) beyond limit [m] ends the world, as
  diverged (DIVERGED_TORN), or as the slip already under way when a finger's loss clock runs
  (lost_since, relative [s]).

  Runs before direction_events_kernel, so lost_since is the previous step's, as in C.
  """
  w = wp.tid()
  if done[w] != 0:
    return
  if largest[w] > limit:
    k = step[0]
    done[w] = 1
    end_step[w] = k + 1
    first = float(wp.inf)  # the earliest running loss clock (NaN: that finger holds)
    for f in range(2):
      if not wp.isnan(lost_since[w, f]):
        first = wp.min(first, lost_since[w, f])
    if first == wp.inf:
      spread[w] = largest[w]
      diverged[w] = DIVERGED_TORN
    else:
      loss_time[w] = first


@wp.kernel
def record_nodes_kernel(
  table: wp.array2d(dtype=float),
  step: wp.array(dtype=int),
  done: wp.array(dtype=int),
  flexvert_xpos: wp.array2d(dtype=wp.vec3),
  vert_start: int,
  nodes: wp.array3d(dtype=wp.vec3),
):
  """Reorientation: copies a running world's nodes into the slots whose angle this step reached."""
  w, v = wp.tid()
  k = wp.min(step[0], table.shape[0] - 1)
  if done[w] != 0:
    return
  for slot in range(int(table[k, TRAJ_REC_FIRST]), int(table[k, TRAJ_REC_LAST])):
    nodes[w, slot, v] = flexvert_xpos[w, vert_start + v]


@wp.kernel
def finish_recording_kernel(
  table: wp.array2d(dtype=float),
  step: wp.array(dtype=int),
  slots: int,
  done: wp.array(dtype=int),
  end_step: wp.array(dtype=int),
):
  """Reorientation: a world that recorded its last angle is done (C breaks there)."""
  w = wp.tid()
  k = wp.min(step[0], table.shape[0] - 1)
  if done[w] == 0 and int(table[k, TRAJ_REC_LAST]) >= slots:
    done[w] = 1
    end_step[w] = k + 1


@wp.kernel
def tick_kernel(step: wp.array(dtype=int)):
  step[0] = step[0] + 1
