"""2 s squeeze and hold at the production time step with the co-rotational plugin, without NaN.

Two scenes: a grid cube between box fingers, and the shipped primitives in the real pipeline
(`_primitive_squeeze.py`), every paper modulus on each. The prism is here; the spheroid and the cup
are in `test_elasticity_squeeze_curved.py`, so a parallel test run (pytest -n, files kept whole)
spreads the 12 primitive cases over workers. Measured per case with
the scene defaults (pytest --durations, 2-core machine): prism 23-41 s, spheroid 70 s (2e9) to
144 s (2e4, CG at its 1000-iteration cap for much of the squeeze), cup 90 s (2e9) to 109 s (2e4).
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from mjdefgrasp import elasticity
from mjdefgrasp.material import PAPER_MODULI, Material

from _elasticity_scenes import compile_model, grid_xml
from _primitive_squeeze import DURATION, FORCE_MULTIPLE, GRAVITY, check_primitive_squeeze

pytestmark = pytest.mark.skipif(not elasticity.is_available(), reason="plugin library not built")

TIMESTEP = 0.001  # [s], the grasp tests' step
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


@pytest.mark.slow
@pytest.mark.parametrize("young", PAPER_MODULI)
def test_prism_squeeze_and_hold_is_stable(young):
  check_primitive_squeeze("prism", young)
