"""The Warp controller kernels equal the NumPy controllers the MuJoCo C backend runs; the contact
filter keeps degenerate contacts out of the solve; the device's element stresses equal NumPy's."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

wp = pytest.importorskip("warp")
mjw = pytest.importorskip("mujoco_warp")

from mujoco_warp._src import constraint as mjw_constraint  # noqa: E402

from mjdefgrasp.backends import warp as warp_backend  # noqa: E402
from mjdefgrasp.backends import warp_kernels as kernels  # noqa: E402
from mjdefgrasp.backends import warp_stress  # noqa: E402
from mjdefgrasp.elasticity import constitutive  # noqa: E402
from mjdefgrasp.hand import control, rotations  # noqa: E402
from mjdefgrasp.hand.target import HandTarget  # noqa: E402
from mjdefgrasp.material import ElasticModel, Material  # noqa: E402
from mjdefgrasp.protocol import squeeze  # noqa: E402
from mjdefgrasp.protocol.config import ProtocolConfig  # noqa: E402
from mjdefgrasp.tetra.tetmesh import structured_box  # noqa: E402

FLOAT32_RTOL = 2e-5


@pytest.fixture(autouse=True)
def _cpu():
  with wp.ScopedDevice("cpu"):
    yield


def test_squeeze_kernel_follows_squeeze_step_through_every_phase():
  rng = np.random.default_rng(0)
  protocol = ProtocolConfig()
  dt = 2.0**-10  # step times exact in float32: no ties at the ramp and settle-window boundaries
  s_params, _ = warp_backend._params(protocol, dt)
  nworld, steps = 6, 1000
  target = rng.uniform(2.0, 8.0, nworld)
  state = squeeze.initial_state(nworld)
  dev = dict(
    phase=wp.zeros(nworld, dtype=int), contact_time=wp.array(np.full(nworld, np.nan, np.float32)),
    contact_separation=wp.array(np.full(nworld, np.nan, np.float32)), filtered=wp.zeros((nworld, 2), dtype=float),
    integral=wp.zeros((nworld, 2), dtype=float), within_since=wp.array(np.full(nworld, np.nan, np.float32)),
    converged_time=wp.array(np.full(nworld, np.nan, np.float32)),
  )
  ctrl = wp.zeros((nworld, 2), dtype=float)
  ramp_from = wp.zeros(nworld, dtype=float)
  touch_at = rng.integers(20, 80, (nworld, 2))
  # the reorientation fork raises the target of converged worlds (to F_slip) and ramps again
  raise_at, raised = 500, np.arange(nworld) % 2 == 0
  seen = set()
  for k in range(steps):
    t = k * dt
    if k == raise_at:
      assert np.all(state.phase[raised] == squeeze.SqueezePhase.CONVERGED)
      lifted = squeeze.raise_target(state, time=t, previous_target=target)
      pick = lambda a, b: np.where(raised.reshape((-1,) + (1,) * (np.ndim(a) - 1)), a, b)  # noqa: E731
      state = squeeze.SqueezeState(**{f: pick(getattr(lifted, f), getattr(state, f)) for f in lifted.__dataclass_fields__})
      target = np.where(raised, 3.0 * target, target)
      dev["phase"].assign(state.phase.astype(np.int32))
      for name in ("contact_time", "within_since", "converged_time"):
        dev[name].assign(getattr(state, name).astype(np.float32))
      ramp_from.assign(state.ramp_from.astype(np.float32))
    q = rng.uniform(0.0, 0.04, (nworld, 2))
    v = rng.normal(scale=0.05, size=(nworld, 2))
    in_contact = k >= touch_at
    depth = np.where(in_contact, rng.uniform(0.0, 3e-4, (nworld, 2)), 0.0)
    # forces that settle at the set point, so the law reaches CONVERGED
    force = np.where(in_contact, 0.5 * target[:, None] * (1 + 0.01 * rng.normal(size=(nworld, 2))), 0.0)
    force = np.where(raised[:, None] & (k >= raise_at) & (k < raise_at + 60), 0.5 * force, force)  # lags the new ramp
    expected, state = squeeze.squeeze_step(
      state, time=t, timestep=dt, finger_position=q, finger_velocity=v, finger_force=force,
      in_contact=in_contact, finger_depth=depth, target_force=target, config=protocol.squeeze,
    )
    wp.launch(
      kernels.squeeze_kernel, dim=nworld,
      inputs=[
        s_params, wp.array(np.full(nworld, t, np.float32)), wp.array(q.astype(np.float32)),
        wp.array(v.astype(np.float32)), wp.vec2i(0, 1), wp.vec2i(0, 1), wp.array(force.astype(np.float32)),
        wp.array(in_contact.astype(np.int32)), wp.array(depth.astype(np.float32)), wp.array(target.astype(np.float32)),
        ramp_from, wp.vec2i(0, 1),
        dev["phase"], dev["contact_time"], dev["contact_separation"], dev["filtered"], dev["integral"],
        dev["within_since"], dev["converged_time"],
      ],
      outputs=[ctrl],
    )
    np.testing.assert_array_equal(dev["phase"].numpy(), state.phase)
    np.testing.assert_allclose(ctrl.numpy(), expected, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(dev["filtered"].numpy(), state.filtered_force, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(dev["converged_time"].numpy(), state.converged_time, atol=1e-6)
    # the pad-to-surface separation at first contact: q - h·v plus each pad's depth
    np.testing.assert_allclose(dev["contact_separation"].numpy(), state.contact_separation, atol=1e-7)
    seen.update(state.phase.tolist())
  assert seen == {0, 1, 2}
  assert np.all(state.converged_time[raised] > raise_at * dt)  # converged again, at the raised target


def test_hand_control_kernel_equals_hand_control():
  rng = np.random.default_rng(1)
  nworld, nbody = 5, 3
  quat = rotations.normalize(rng.normal(size=(nworld, 4)))
  pose = np.concatenate([rng.normal(scale=0.1, size=(nworld, 3)), quat], axis=1)
  omega = rng.normal(size=(nworld, 3))
  linvel = rng.normal(scale=0.1, size=(nworld, 3))
  body_mass = np.array([0.9, 0.05, 0.05])
  body_inertia = rng.uniform(1e-6, 1e-3, (nbody, 3))
  xipos = pose[:, None, :3] + rng.normal(scale=0.05, size=(nworld, nbody, 3))
  ximat = rotations.to_matrix(rotations.normalize(rng.normal(size=(nworld, nbody, 4))))
  target = HandTarget(
    position=pose[:, :3] + rng.normal(scale=1e-3, size=(nworld, 3)),
    quat=rotations.normalize(quat + rng.normal(scale=1e-2, size=(nworld, 4))),
    linear_velocity=rng.normal(size=(nworld, 3)), angular_velocity=rng.normal(size=(nworld, 3)),
    linear_acceleration=rng.normal(size=(nworld, 3)), angular_acceleration=rng.normal(size=(nworld, 3)),
  )
  gains = control.HandGains()
  inertia = control.composite_inertia(body_mass, body_inertia, xipos, ximat, pose[:, :3])
  expected = control.hand_control(pose, np.concatenate([linvel, omega], axis=1), target, gains, inertia=inertia)

  # the free joint stores the angular velocity in the body frame
  local_omega = np.einsum("wji,wj->wi", rotations.to_matrix(quat), omega)
  qpos = pose.astype(np.float32)
  qvel = np.concatenate([linvel, local_omega], axis=1).astype(np.float32)
  ctrl = wp.zeros((nworld, 6), dtype=float)
  f32 = lambda a, dtype=wp.vec3: wp.array(np.asarray(a, np.float32), dtype=dtype)  # noqa: E731
  wp.launch(
    kernels.hand_control_kernel, dim=nworld,
    inputs=[
      wp.array(qpos), wp.array(qvel), f32(xipos), f32(ximat, wp.mat33), 0, 0, wp.array(np.arange(nbody, dtype=np.int32)),
      f32(body_mass, float), f32(body_inertia), gains.linear_frequency**2, 2 * gains.damping_ratio * gains.linear_frequency,
      gains.angular_frequency**2, 2 * gains.damping_ratio * gains.angular_frequency, f32(target.position),
      f32(target.quat, wp.vec4), f32(target.linear_velocity), f32(target.angular_velocity),
      f32(target.linear_acceleration), f32(target.angular_acceleration), wp.array(np.arange(6, dtype=np.int32)),
    ],
    outputs=[ctrl],
  )
  scale = np.abs(expected).max(axis=1, keepdims=True)
  assert np.abs(ctrl.numpy() - expected).max() < 1e-4 * scale.max()


def test_fork_copies_each_source_world_state():
  import mujoco

  model = mujoco.MjModel.from_xml_string(
    '<mujoco><worldbody><body><freejoint/><geom size="0.1"/></body></worldbody></mujoco>'
  )
  seed = mujoco.MjData(model)
  sizes = warp_backend.BufferSizes(nconmax=8, nccdmax=8, njmax=32)
  d = warp_backend.put_batch(model, seed, 3, sizes)
  qpos = np.tile(seed.qpos, (3, 1)).astype(np.float32)
  qpos[:, 0] = [1.0, 2.0, 3.0]
  d.qpos.assign(qpos)
  d.qvel.assign(np.arange(18, dtype=np.float32).reshape(3, 6))
  d.time.assign(np.array([0.1, 0.2, 0.3], np.float32))
  out = warp_backend.fork(model, seed, d, np.array([2, 2, 0, 1]), sizes)
  assert out.nworld == 4
  np.testing.assert_array_equal(out.qpos.numpy(), qpos[[2, 2, 0, 1]])
  np.testing.assert_array_equal(out.qvel.numpy(), d.qvel.numpy()[[2, 2, 0, 1]])
  np.testing.assert_allclose(out.time.numpy(), [0.3, 0.3, 0.1, 0.2])


def test_contact_filter_keeps_degenerate_contacts_out_of_the_solve():
  # Two worlds of a box resting on a plane (four corner contacts each); real collision first,
  # then one contact of world 1 gets a NaN point and another a zero normal, as float32 EPA
  # returned them for an element lying flat on the platform.
  model = mujoco.MjModel.from_xml_string("""
  <mujoco><worldbody><geom type="plane" size="1 1 0.1"/>
    <body pos="0 0 0.0099"><freejoint/><geom type="box" size="0.02 0.02 0.01"/></body>
  </worldbody></mujoco>""")
  data = mujoco.MjData(model)
  mujoco.mj_forward(model, data)
  m = warp_backend.put_warp_model(model)
  degenerate = warp_backend.install_contact_filter(m, 2)
  d = mjw.put_data(model, data, nworld=2, nconmax=8, njmax=64)
  mjw.forward(m, d)
  nacon = int(d.nacon.numpy()[0])
  assert nacon == 8 and degenerate.numpy().tolist() == [0, 0]  # finite contacts pass untouched
  rows = d.nefc.numpy().copy()

  worlds = d.contact.worldid.numpy()[:nacon]
  bad = np.flatnonzero(worlds == 1)[:2]
  pos, frame = d.contact.pos.numpy(), d.contact.frame.numpy()
  pos[bad[0]] = np.nan
  frame[bad[1], 0] = 0.0
  d.contact.pos.assign(pos)
  d.contact.frame.assign(frame)
  m.callback.contactfilter(m, d)
  constraint = d.contact.type.numpy()[:nacon] & int(warp_backend.ContactType.CONSTRAINT)
  assert np.flatnonzero(constraint == 0).tolist() == sorted(bad.tolist())
  assert degenerate.numpy().tolist() == [0, 2]
  m.callback.contactfilter(m, d)  # already out of the solve: not counted twice
  assert degenerate.numpy().tolist() == [0, 2]

  mjw_constraint.make_constraint(m, d)
  # every contact has the same rows (condim 3, default cone): world 1 keeps those of 2 of its 4 contacts
  assert rows[0] == rows[1] > 0 and d.nefc.numpy().tolist() == [rows[0], rows[1] // 2]


def test_direction_checks_match_torn_apart_and_the_finite_check():
  # The direction batch's per-step checks on made-up states, against the NumPy spread the C
  # backend's torn_apart uses. Two vertices of another flex sit in front of the object's, far
  # away: read as the object's, they would tear world 0 apart.
  import types

  from mjdefgrasp.backends import warp_dynamic
  from mjdefgrasp.metrics.deformation import spread

  rng = np.random.default_rng(7)
  nworld, nvert, vert_start, nq = 7, 5, 2, 9  # nq > nvert: the finite check reaches past the nodes
  rest = rng.uniform(-0.02, 0.02, size=(nvert, 3))
  limit = 2.0 * float(spread(rest))
  nodes = np.tile(rest, (nworld, 1, 1)) + [0.3, -0.1, 0.05]
  nodes[1] = 3.0 * rest + 0.2  # torn apart, both fingers holding: diverged
  nodes[2] = 3.0 * rest  # torn apart with finger 0's loss clock running: the slip is the outcome
  nodes[4] = 3.0 * rest  # already done: left as it was
  nodes[5, 1] = np.nan  # a non-finite node: the finite check's, not a spread
  xpos = np.concatenate([np.full((nworld, vert_start, 3), 5.0), nodes], axis=1)
  qpos, qvel = np.zeros((nworld, nq)), np.zeros((nworld, nq))
  qvel[3, nq - 1] = np.inf
  qpos[5, 0] = np.nan
  count = np.ones((nworld, 2), dtype=np.int32)
  count[6] = 0  # both fingers off: their loss clocks start
  lost_since = np.full((nworld, 2), np.nan)
  lost_since[2, 0] = 0.003
  done = np.zeros(nworld, dtype=np.int32)
  done[4] = 1
  timestep, step = 1e-3, 9
  f32 = lambda a: wp.array(np.asarray(a, np.float32), dtype=float)  # noqa: E731
  checks = warp_dynamic.DirectionChecks(
    nworld, nq=nq, nv=nq, vert_start=vert_start, nvert=nvert, spread_limit=limit, timestep=timestep, grace=0.05,
  )
  batch = types.SimpleNamespace(
    done=wp.array(done, dtype=int), diverged=wp.zeros(nworld, dtype=int), lost_since=f32(lost_since),
    loss_time=f32(np.full(nworld, np.nan)), end_step=wp.zeros(nworld, dtype=int), spread=wp.zeros(nworld, dtype=float),
  )
  d = types.SimpleNamespace(qpos=f32(qpos), qvel=f32(qvel), flexvert_xpos=wp.array(xpos.astype(np.float32), dtype=wp.vec3))
  step_counter, finger_count = wp.array([step], dtype=int), wp.array(count, dtype=int)
  checks.launch(d, step_counter, finger_count, **vars(batch))

  assert batch.done.numpy().tolist() == [0, 1, 1, 1, 1, 1, 0]
  assert batch.diverged.numpy().tolist() == [0, kernels.DIVERGED_TORN, 0, kernels.DIVERGED_NONFINITE, 0,
                                             kernels.DIVERGED_NONFINITE, 0]
  assert batch.end_step.numpy().tolist() == [0, step + 1, step + 1, step + 1, 0, step + 1, 0]
  assert batch.spread.numpy()[1] == pytest.approx(spread(nodes[1]), rel=FLOAT32_RTOL)
  assert batch.spread.numpy()[[0, 2, 3, 4, 5, 6]].tolist() == [0.0] * 6
  loss = batch.loss_time.numpy()
  assert loss[2] == pytest.approx(0.003) and np.isnan(np.delete(loss, 2)).all()
  np.testing.assert_allclose(batch.lost_since.numpy()[6], [(step + 1) * timestep] * 2, rtol=FLOAT32_RTOL)
  assert np.isnan(batch.lost_since.numpy()[0]).all()
  # the checks clear their sums each step: run again, world 0 stays sound
  checks.launch(d, step_counter, finger_count, **vars(batch))
  assert batch.done.numpy()[0] == 0 and checks.largest.numpy()[0] == pytest.approx(spread(nodes[0]), rel=FLOAT32_RTOL)


@pytest.mark.parametrize("model", [ElasticModel.COROTATIONAL, ElasticModel.STVK, ElasticModel.NEOHOOKEAN])
def test_element_von_mises_on_the_device_equals_element_stress(model):
  # states of shape (2, 3): rigid motions of the reference (zero stress), rotated homogeneous
  # stretch-and-shear with jitter, and one element pushed through its opposite face (NaN)
  mesh = structured_box((0.03, 0.04, 0.05), (3, 4, 4))
  material = Material(model=model, young=2e5, poisson=0.3)
  rng = np.random.default_rng(4)
  offset = np.array([0.3, -0.2, 0.1])  # the scene's world placement: stress sees edges only
  states = []
  for k in range(6):
    rotation = rotations.to_matrix(rotations.normalize(rng.standard_normal(4)))
    stretch = np.eye(3) if k < 2 else np.eye(3) + 0.08 * rng.standard_normal((3, 3))
    nodes = mesh.nodes @ (rotation @ stretch).T + offset
    if k >= 2:
      nodes = nodes + 2e-4 * rng.standard_normal(nodes.shape)
    if k == 5:
      tet = mesh.tets[7]
      nodes[tet[0]] += 2.2 * (nodes[tet[1:]].mean(axis=0) - nodes[tet[0]])
    states.append(nodes)
  positions = np.asarray(states, dtype=np.float32).reshape(2, 3, mesh.num_nodes, 3)
  shape = constitutive.reference_shape(mesh)

  got = warp_stress.element_von_mises(material, shape, wp.array(positions, dtype=wp.vec3))
  want = constitutive.element_stress(material, shape, positions.astype(np.float64)).von_mises

  assert got.shape == (2, 3, mesh.num_elements)
  assert np.array_equal(np.isnan(got), np.isnan(want)) and np.isnan(want[1, 2]).any()
  # rigid motions: what float32 positions 0.3 m from the origin leave (their rounding, 2e-8 m on
  # 1 cm edges, is a strain of order 1e-6)
  assert np.all(np.abs(got[0, :2]) < 1e-5 * material.young)
  scale = np.nanmax(want)
  assert scale > 1e-3 * material.young
  np.testing.assert_allclose(np.nan_to_num(got), np.nan_to_num(want), rtol=0, atol=1e-9 * scale)


def test_element_von_mises_of_a_rigid_material_is_zero():
  mesh = structured_box((0.03, 0.03, 0.03), (2, 2, 2))
  shape = constitutive.reference_shape(mesh)
  nodes = wp.array(np.tile(mesh.nodes.astype(np.float32), (4, 1, 1)), dtype=wp.vec3)
  out = warp_stress.element_von_mises(Material(model=ElasticModel.RIGID), shape, nodes)
  assert out.shape == (4, mesh.num_elements) and not out.any()
