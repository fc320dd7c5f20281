"""MuJoCo C runs: a bad state fails the grasp with its reason (never an autoreset restart), and
steps whose constraint solve stopped at the iteration cap are counted (solver_warnings)."""

from __future__ import annotations

import copy
import dataclasses
import re

import mujoco
import numpy as np
import pytest

from mjdefgrasp import Material
from mjdefgrasp.backends import mujoco_c
from mjdefgrasp.dataset.schema import GraspStatus
from mjdefgrasp.mesh.source import load_object
from mjdefgrasp.protocol.config import PickupConfig, ProtocolConfig
from mjdefgrasp.scene.build import build_scene
from test_pickup import BESIDE, CENTRED  # BESIDE: the fingers close on nothing

SHORT = ProtocolConfig(pickup=PickupConfig(hold_time=0.2))


@pytest.fixture(scope="module")
def prism():
  return mujoco_c.prepare(build_scene(load_object("prism"), Material(young=2e5)), SHORT)


def _poisoned(gm, field: str, value: float):
  """gm whose settled state has one object degree of freedom's position or velocity set to value."""
  data = mujoco.MjData(gm.model)
  mujoco.mj_setState(gm.model, data, gm.settled_state, mujoco_c._STATE)
  node_bodies = gm.model.flex_vertbodyid[gm.model.flex_vertbodyid >= 0]
  joint = gm.model.body_jntadr[node_bodies[gm.model.body_jntnum[node_bodies] > 0][0]]
  address = gm.model.jnt_qposadr[joint] if field == "qpos" else gm.model.jnt_dofadr[joint]
  getattr(data, field)[address] = value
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
