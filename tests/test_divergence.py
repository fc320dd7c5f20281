"""MuJoCo C runs: a bad state fails the grasp with its reason (never an autoreset restart), an
object torn apart in a dynamic test fails that direction and is named in the row, and steps whose
constraint solve stopped at the iteration cap are counted (solver_warnings)."""

from __future__ import annotations

import copy
import dataclasses
import re

import mujoco
import numpy as np
import pytest

from mjdefgrasp import Material
from mjdefgrasp.api import Test, _divergences, _dynamic_outcome
from mjdefgrasp.backends import mujoco_c
from mjdefgrasp.dataset.schema import GraspStatus
from mjdefgrasp.mesh.source import load_object
from mjdefgrasp.protocol.config import PickupConfig, ProtocolConfig
from mjdefgrasp.protocol.dynamic import DynamicTest
from mjdefgrasp.scene.build import build_scene
from test_pickup import BESIDE, CENTRED  # BESIDE: the fingers close on nothing

SHORT = ProtocolConfig(pickup=PickupConfig(hold_time=0.2))


@pytest.fixture(scope="module")
def prism():
  return mujoco_c.prepare(build_scene(load_object("prism"), Material(young=2e5)), SHORT)


def _node_address(model, field: str) -> int:
  """Index into qpos or qvel (field) of the first object node's first degree of freedom."""
  node_bodies = model.flex_vertbodyid[model.flex_vertbodyid >= 0]
  joint = model.body_jntadr[node_bodies[model.body_jntnum[node_bodies] > 0][0]]
  return int(model.jnt_qposadr[joint] if field == "qpos" else model.jnt_dofadr[joint])


def _poisoned(gm, field: str, value: float):
  """gm whose settled state has one object degree of freedom's position or velocity set to value."""
  data = mujoco.MjData(gm.model)
  mujoco.mj_setState(gm.model, data, gm.settled_state, mujoco_c._STATE)
  getattr(data, field)[_node_address(gm.model, field)] = value
  state = np.empty_like(gm.settled_state)
  mujoco.mj_getState(gm.model, data, state, mujoco_c._STATE)
  return dataclasses.replace(gm, settled_state=state)


# a velocity beyond mjMAXVAL (1e10) moves its node as far in one step: either may be flagged first
@pytest.mark.parametrize("field, value, kind", [("qvel", 1e12, "(velocity|position)"), ("qpos", np.nan, "position")])
def test_bad_state_fails_the_grasp_with_its_reason(prism, field, value, kind):
  # MuJoCo's autoreset would put the model back at qpos0 and go on: the grasp would then squeeze
  # an object that never settled and could come out ok
  assert prism.model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_AUTORESET
  result, fork, _ = mujoco_c.run_grasp(_poisoned(prism, field, value), CENTRED, pickup=True, acceleration_fork=True)
  assert result.status is GraspStatus.SIM_FAILED and fork is None
  assert re.fullmatch(rf"MuJoCo flagged a bad {kind} \(q(pos|vel)\[\d+\]\)", result.failure_reason), result.failure_reason
  assert result.sim_time <= mujoco_c._CHECK_EVERY * prism.model.opt.timestep + 1e-12
  assert np.isnan(result.stress_max) and np.isnan(result.pickup_success)


def test_steps_at_the_solver_iteration_cap_are_counted(prism):
  capped_model = copy.copy(prism.model)
  capped_model.opt.iterations = 1
  capped = dataclasses.replace(prism, model=capped_model)
  result, _, _ = mujoco_c.run_grasp(capped, BESIDE)
  steps = round(result.sim_time / prism.model.opt.timestep)
  # the object rests on the platform throughout, so every step has contacts to solve
  assert result.status is GraspStatus.NO_CONTACT and steps > 100
  assert result.solver_warnings == steps
  again, _, _ = mujoco_c.run_grasp(prism, BESIDE)
  assert again.status is GraspStatus.NO_CONTACT and again.sim_time == result.sim_time
  assert again.solver_warnings < steps


def exploded(gm, fork, speed: float, *, shift=(0.0, 0.0, 0.0)):
  """fork whose object nodes all move straight away from their centroid at speed [m/s]: finite,
  far below what MuJoCo flags (1e10), so only the spread bound can see the object come apart.
  shift: the object moved by this much [m] (out of the fingers: a slip under way)."""
  model = gm.model
  data = mujoco.MjData(model)
  mujoco.mj_setState(model, data, fork.state, mujoco_c._STATE)
  mujoco.mj_forward(model, data)  # flexvert_xpos and the joint axes
  centre = data.flexvert_xpos.mean(axis=0)
  for vertex, body in enumerate(model.flex_vertbodyid):
    outward = data.flexvert_xpos[vertex] - centre
    outward /= np.linalg.norm(outward)
    for joint in range(model.body_jntadr[body], model.body_jntadr[body] + model.body_jntnum[body]):
      data.qvel[model.jnt_dofadr[joint]] = speed * data.xaxis[joint] @ outward
      data.qpos[model.jnt_qposadr[joint]] += data.xaxis[joint] @ np.asarray(shift)
  state = np.empty_like(fork.state)
  mujoco.mj_getState(model, data, state, mujoco_c._STATE)
  return dataclasses.replace(fork, state=state)


TORN = r"runaway: the object spread to (\d+(\.\d*)?) times its rest size"


def test_a_non_finite_object_is_not_called_torn_apart(prism):
  # a NaN spread is named by check_state, which run_direction calls after it every step
  data = mujoco.MjData(prism.model)
  mujoco.mj_setState(prism.model, data, prism.settled_state, mujoco_c._STATE)
  mujoco.mj_forward(prism.model, data)
  limit = prism.protocol.divergence.max_spread * float(mujoco_c.spread(prism.reference.nodes))
  assert mujoco_c.torn_apart(prism, data, limit) == ""
  data.flexvert_xpos[0] = 10.0
  assert re.fullmatch(TORN, mujoco_c.torn_apart(prism, data, limit))
  data.flexvert_xpos[0] = np.nan
  assert mujoco_c.torn_apart(prism, data, limit) == ""


@pytest.fixture(scope="module")
def fork(prism):
  result, fork, _ = mujoco_c.run_grasp(prism, CENTRED, pickup=True, acceleration_fork=True)
  assert fork is not None, result.failure_reason
  return fork


@pytest.mark.parametrize("test", [DynamicTest.LINEAR, DynamicTest.REORIENT])
def test_object_torn_apart_in_a_dynamic_test_fails_the_direction(prism, fork, test):
  # the hand moves at m/s and hundreds of rad/s here, so only the object's own spread can tell
  sound = mujoco_c.run_direction(prism, fork, test, 0)
  assert not sound.diverged and not sound.failure_reason.startswith("runaway")
  run = mujoco_c.run_direction(prism, exploded(prism, fork, 100.0), test, 0)
  match = re.fullmatch(TORN, run.failure_reason)
  assert run.diverged and match, run.failure_reason
  assert float(match.group(1)) > prism.protocol.divergence.max_spread
  # the first check sees the state its step started from, the fork's own: caught at the next
  assert run.sim_time <= (mujoco_c._CHECK_EVERY + 1) * prism.model.opt.timestep + 1e-12
  assert np.isnan(run.failure_acceleration)
  if test is DynamicTest.REORIENT:
    assert np.all(np.isnan(run.deformation))
  off = dataclasses.replace(prism, protocol=dataclasses.replace(
    prism.protocol, divergence=dataclasses.replace(prism.protocol.divergence, max_spread=np.inf)))
  unchecked = mujoco_c.run_direction(off, exploded(prism, fork, 100.0), test, 0)
  # without the bound the torn object's lost contacts read as a result, as before it existed
  assert not unchecked.diverged
  if test is DynamicTest.LINEAR:
    assert np.isfinite(unchecked.failure_acceleration) and not unchecked.timed_out


def test_a_state_gone_non_finite_between_checks_fails_the_direction_at_once(prism, fork):
  # the node goes NaN inside the 4th step (MuJoCo's control callback runs within mj_step), off
  # the squeeze's every-_CHECK_EVERY-steps rhythm: the direction must end there, not run on
  address, dt, calls = _node_address(prism.model, "qpos"), prism.model.opt.timestep, []

  def poison(model, data):
    calls.append(data.time)
    if len(calls) == 4:
      data.qpos[address] = np.nan

  mujoco.set_mjcb_control(poison)
  try:
    run = mujoco_c.run_direction(prism, fork, DynamicTest.REORIENT, 0)
  finally:
    mujoco.set_mjcb_control(None)
  assert run.diverged and re.fullmatch(r"non-finite state \(NaN or inf\)|MuJoCo flagged a bad .*", run.failure_reason), (
    run.failure_reason)
  assert run.sim_time <= 5 * dt + 1e-12
  assert np.all(np.isnan(run.deformation)) and np.all(np.isnan(run.stresses))


def _direction(test: DynamicTest, k: int, *, diverged: bool = False) -> mujoco_c.DirectionResult:
  return mujoco_c.DirectionResult(
    test=test, direction=k, failure_acceleration=np.nan if diverged else 20.0, diverged=diverged,
    failure_reason="runaway: the object spread to 3 times its rest size" if diverged else "",
    positions=np.zeros((4, 1, 3)), stresses=np.zeros((4, 1)),
    deformation=np.full(4, np.nan if diverged else 1e-3),
  )


@pytest.mark.parametrize("test, column", [(Test.LINEAR, "linear_instability"), (Test.REORIENT, "deformation_controllability")])
def test_a_diverged_direction_blanks_its_test_and_is_named(test, column):
  dynamic = DynamicTest(test.value)
  runs = {test: {k: _direction(dynamic, k) for k in range(16)}}
  columns, _ = _dynamic_outcome((test,), {test: True}, runs, 1, 1)
  assert np.isfinite(columns[column]) and _divergences(runs) == []
  runs[test][3] = _direction(dynamic, 3, diverged=True)
  columns, _ = _dynamic_outcome((test,), {test: True}, runs, 1, 1)
  # the other 15 directions are sound, but a maximum or mean without the 16th would be biased
  assert np.isnan(columns[column])
  assert _divergences(runs) == [f"{test.value} direction 3: runaway: the object spread to 3 times its rest size"]
