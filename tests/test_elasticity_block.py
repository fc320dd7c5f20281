"""A block squeezed between frictionless plates (sides free): uniaxial stress, against theory.

Theory (uniaxial stress, stretch λ along z, lateral stretch a free):
  co-rotational (R = I): lateral P = 0 gives a − 1 = −ν(λ − 1), and P_zz = E(λ − 1) exactly;
  StVK: lateral S = 0 gives a² − 1 = −ν(λ² − 1), and P_zz = E λ(λ² − 1)/2.
So at 1 % compression both give |F| ≈ E·A·ε (0.9851 E A ε for StVK), and at 30 % the
co-rotational block pushes back with 0.300 E A against StVK's 0.1785 E A (1.68×): StVK softens in
compression (its nominal stress peaks at 0.19 E near λ = 0.58 and then falls).

The plates are kinematic: the z dofs of the top and bottom vertex layers get a large armature
(so their reaction barely moves them) and their z position is prescribed each step, while their
x, y and every interior dof move freely (frictionless contact, free sides). The reaction is the
elastic force on the plate layer at rest.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from mjdefgrasp import elasticity
from mjdefgrasp.material import Material

from _elasticity_scenes import grid_xml, reference_mesh, vertex_qpos_adr

COUNT = 4  # vertices per side
SPACING = 0.01  # [m]
HEIGHT = (COUNT - 1) * SPACING  # [m]
PLATE_ARMATURE = 1e3  # [kg], ≫ the block's 27 g
STEPS = 400  # 0.2 s ramp + 0.2 s hold at 1 ms

needs_plugin = pytest.mark.skipif(not elasticity.is_available(), reason="plugin library not built")


def _squeeze(model: str, young: float, strain: float):
  mat = Material(model=model, young=young, poisson=0.3, damping=0.002)
  xml = grid_xml(mat, count=COUNT, spacing=SPACING, gravity=False, contact='<contact contype="0" conaffinity="0"/>')
  spec = mujoco.MjSpec.from_string(xml)
  elasticity.apply_to_spec(spec, mat, flex_name="object")
  zs = np.array([b.pos[2] for b in spec.bodies[1:]])
  for body in spec.bodies[1:]:
    if min(abs(body.pos[2] - zs.max()), abs(body.pos[2] - zs.min())) < 1e-9:
      for joint in body.joints:
        if np.allclose(joint.axis, [0, 0, 1]):
          # armature must be set before compiling: the discrete integrator factors M at compile
          joint.armature = PLATE_ARMATURE
  m = spec.compile()
  d = mujoco.MjData(m)
  ref = reference_mesh(m).nodes
  layer = np.round((ref[:, 2] - ref[:, 2].min()) / SPACING).astype(int)
  top, bottom = layer == COUNT - 1, layer == 0
  qadr = vertex_qpos_adr(m)
  dadr = np.array([[m.jnt_dofadr[m.body_jntadr[b] + k] for k in range(3)] for b in m.flex_vertbodyid])
  for i in range(STEPS):
    s = min(1.0, (i + 1) / (STEPS // 2))
    d.qpos[qadr[top, 2]], d.qpos[qadr[bottom, 2]] = -0.5 * strain * HEIGHT * s, 0.5 * strain * HEIGHT * s
    d.qvel[dadr[top, 2]] = d.qvel[dadr[bottom, 2]] = 0.0
    mujoco.mj_step(m, d)
  d.qvel[:] = 0.0
  mujoco.mj_forward(m, d)
  assert np.isfinite(d.qpos).all()
  f = d.qfrc_passive[dadr]
  reaction = f[top, 2].sum()  # elastic push on the top plate, upward [N]
  free = np.concatenate([f[~(top | bottom)].ravel(), f[top | bottom, :2].ravel()])
  x = d.flexvert_xpos
  return reaction, np.abs(free).max() / abs(reaction), (x[:, 0].max() - x[:, 0].min()) / HEIGHT


def _theory(model: str, lam: float, nu: float = 0.3) -> tuple[float, float]:
  """(|P_zz| / E, lateral stretch) of uniaxial stress at stretch λ."""
  if model == "corotational":
    return 1.0 - lam, 1.0 - nu * (lam - 1.0)
  return -lam * (lam**2 - 1.0) / 2.0, np.sqrt(1.0 - nu * (lam**2 - 1.0))


@needs_plugin
@pytest.mark.parametrize("model", ["corotational", "stvk"])
def test_one_percent_compression_gives_EA_epsilon(model):
  young, strain = 2e5, 0.01
  reaction, residual, lateral = _squeeze(model, young, strain)
  area = HEIGHT**2
  assert abs(reaction / (young * area * strain) - 1.0) < 0.03
  assert residual < 1e-4  # free dofs are in equilibrium: sides free, plates frictionless
  p_theory, lateral_theory = _theory(model, 1.0 - strain)
  assert reaction / (young * area) == pytest.approx(p_theory, rel=1e-4)
  assert lateral == pytest.approx(lateral_theory, rel=1e-5)


@needs_plugin
def test_thirty_percent_compression_corotational_vs_stvk():
  young, strain = 2e5, 0.3
  area = HEIGHT**2
  results = {}
  for model in ("corotational", "stvk"):
    reaction, residual, lateral = _squeeze(model, young, strain)
    p_theory, lateral_theory = _theory(model, 1.0 - strain)
    assert residual < 1e-4
    assert reaction / (young * area) == pytest.approx(p_theory, rel=1e-4)  # 0.300 and 0.1785
    assert lateral == pytest.approx(lateral_theory, rel=1e-5)  # 1.090 and 1.0738
    results[model] = reaction
  assert results["corotational"] / results["stvk"] == pytest.approx(0.3 / 0.1785, rel=1e-3)
