"""backends.warp_efm against MuJoCo Warp's own forms, on Warp's CPU device.

* The coalesced K product equals MuJoCo Warp's `_eff_mul_diag_and_csr` product, skipped worlds
  included.
* With the M+K solve only where it is read, a world with constraint rows steps bit for bit as
  under MuJoCo Warp's solve, and runs no PCG iteration; a world without rows (the free cube) gets
  MuJoCo Warp's answer within its tolerance, in fewer iterations from the previous step's solution.
* The one-launch product and preconditioner give MuJoCo Warp's product and preconditioned
  residual on a model with an articulated hand-like tree, a slider and actuators beside the flex
  cube (the grasp scenes' structure), and the steps of that model stay on MuJoCo Warp's.
* install / restore / reset switch the forms, and the backend installs warp_efm.DEFAULT (every form but
  the one-launch product) by default.

On the CPU device a tile block is one thread wide, so there each CSR row is one block's: these
tests check the arithmetic and the wiring into MuJoCo Warp; the lanes of a CUDA block and their
reduction are checked against MuJoCo Warp's product on the GPU by tools/bench_efm.py (README,
Figures).
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

wp = pytest.importorskip("warp")
mjw = pytest.importorskip("mujoco_warp")

from mujoco_warp._src import derivative  # noqa: E402

from mjdefgrasp.backends import warp as warp_backend  # noqa: E402
from mjdefgrasp.backends import warp_efm  # noqa: E402

# a 27-vertex elastic cube under the discrete integrator; FLOOR puts a plane under it
CUBE = """
<mujoco>
  <option timestep="0.001" integrator="discrete" solver="CG" tolerance="1e-6" iterations="200"/>
  <worldbody>
    {floor}
    <flexcomp name="cube" type="grid" count="3 3 3" spacing="0.01 0.01 0.01" pos="0 0 {height}" dim="3" radius="0.001"
              mass="0.027">
      <edge equality="false"/>
      <elasticity young="2e5" poisson="0.3" damping="0.002"/>
      <contact contype="{contype}" conaffinity="{contype}" condim="3" solref="0.005 1"/>
    </flexcomp>
  </worldbody>
</mujoco>"""
FREE = CUBE.format(floor="", height=0.0, contype=0)
# the bottom layer 1 mm into the floor: every world has contact rows from the first step
ON_FLOOR = CUBE.format(floor='<geom type="plane" size="0.1 0.1 0.01"/>', height=0.0095, contype=1)
NWORLD = 3
# the cube on the floor beside a hand-like tree (3 slides, 3 hinges and two finger slides: a dense
# 8-dof block of the mass matrix) and a slider (a 1-dof compact block), with motors and position
# actuators whose kv puts an actuator term into M̂
ARTICULATED = CUBE.format(floor='''<geom type="plane" size="0.1 0.1 0.01"/>
    <body name="hand" pos="0.05 0 0.05">
      <joint type="slide" axis="1 0 0"/><joint type="slide" axis="0 1 0"/><joint name="hand_z" type="slide" axis="0 0 1"/>
      <joint type="hinge" axis="1 0 0"/><joint type="hinge" axis="0 1 0"/><joint type="hinge" axis="0 0 1"/>
      <geom type="box" size="0.01 0.02 0.005" mass="0.3" contype="0" conaffinity="0"/>
      <body pos="0 0.01 -0.01"><joint name="left" type="slide" axis="0 1 0"/>
        <geom type="box" size="0.003 0.003 0.008" mass="0.02" contype="0" conaffinity="0"/></body>
      <body pos="0 -0.01 -0.01"><joint name="right" type="slide" axis="0 -1 0"/>
        <geom type="box" size="0.003 0.003 0.008" mass="0.02" contype="0" conaffinity="0"/></body>
    </body>
    <body pos="-0.05 0 0.02"><joint name="platform" type="slide" axis="0 0 1"/>
      <geom type="box" size="0.01 0.01 0.01" mass="0.1" contype="0" conaffinity="0"/></body>''',
                          height=0.0095, contype=1).replace("</mujoco>", '''  <actuator>
    <motor joint="left"/><motor joint="right"/>
    <position joint="platform" kp="200" kv="20"/><position joint="hand_z" kp="50" kv="5"/>
  </actuator>
</mujoco>''')


@pytest.fixture(autouse=True)
def _cpu_and_reset():
  with wp.ScopedDevice("cpu"):
    yield
  warp_efm.reset()  # later tests get the backend's default again


def _deformed(xml: str, steps: int, *, speed: float = 0.2):
  """The model's worlds `steps` steps after random dof velocities [m/s or rad/s] (K differs from
  world to world) and random controls, and each world's fewest constraint rows over the steps."""
  mjm = mujoco.MjModel.from_xml_string(xml)
  m = mjw.put_model(mjm)
  d = mjw.make_data(mjm, nworld=NWORLD, nconmax=512, njmax=1024)
  rng = np.random.default_rng(0)
  d.qvel.assign((speed * rng.standard_normal((NWORLD, m.nv))).astype(np.float32))
  if mjm.nu:
    d.ctrl.assign(rng.uniform(-1.0, 1.0, (NWORLD, mjm.nu)).astype(np.float32))
  fewest_rows = np.full(NWORLD, np.iinfo(int).max)
  for _ in range(steps):
    mjw.step(m, d)
    fewest_rows = np.minimum(fewest_rows, d.nefc.numpy())
  return mjm, m, d, fewest_rows


def _product(m, d, vec: np.ndarray, skip: np.ndarray | None) -> np.ndarray:
  res = wp.array(np.full(vec.shape, 7.0, np.float32))  # a skipped world keeps what was there
  derivative.eff_mul_m(m, d, res, wp.array(vec), skip=None if skip is None else wp.array(skip))
  return res.numpy()


def test_k_product_equals_mujoco_warps_with_and_without_skipped_worlds():
  _, m, d, _ = _deformed(FREE, steps=5)
  assert m.nefmK > 0 and np.abs(d.efm_K_val.numpy()).max() > 0  # the product under test has work to do
  vec = np.random.default_rng(1).standard_normal((NWORLD, m.nv)).astype(np.float32)
  warp_efm.restore()
  full = _product(m, d, vec, None)
  for skip in (None, np.array([False, True, False])):
    warp_efm.restore()
    reference = _product(m, d, vec, skip)
    warp_efm.install(solve_where_used=False, fused_product=False, fused_prec=False)
    ours = _product(m, d, vec, skip)
    np.testing.assert_allclose(ours, reference, rtol=1e-5, atol=1e-6 * np.abs(reference).max())
    if skip is not None:
      assert np.all(ours[1] == 7.0)
  # the K part, which the swap moved out of MuJoCo Warp's kernel, is a sizeable share of the product
  k_part = wp.zeros((NWORLD, m.nv), dtype=float)
  warp_efm.csr_launch(m.nv, m.efm_K_rownnz, m.efm_K_rowadr, m.efm_K_colind, d.efm_K_val, wp.array(vec),
                      wp.zeros(NWORLD, dtype=bool), k_part, check_skip=False)
  assert np.abs(k_part.numpy()).max() > 0.1 * np.abs(full).max()


def test_one_launch_product_and_preconditioner_equal_mujoco_warps():
  _, m, d, fewest_rows = _deformed(ARTICULATED, steps=5, speed=0.05)
  assert np.all(fewest_rows > 0)  # the cube is on the floor: the preconditioner's folded diagonal has rows in it
  warp_efm.prepare_model(m)
  rng = np.random.default_rng(2)
  vec = rng.standard_normal((NWORLD, m.nv)).astype(np.float32)
  tw_diag = wp.array(rng.uniform(0.5, 2.0, (NWORLD, m.nv)).astype(np.float32))
  # the model takes the paths under test: flex vertex blocks, a dense block and a compact one
  assert warp_efm.fused_product_applies(m, d) and warp_efm.fused_prec_applies(m, d, tw_diag)
  assert sorted(t.size for t in m.M_tiles) == [1, 3, 8] and 3 * m.nefmdof < m.nv

  def forms(install):
    install()
    outs = [_product(m, d, vec, skip) for skip in (None, np.array([False, True, False]))]
    prec = wp.array(np.full(vec.shape, 7.0, np.float32))
    derivative.eff_prec(m, d, prec, wp.array(vec), tw_diag=tw_diag)
    in_place = wp.array(vec)
    derivative.eff_prec(m, d, in_place, in_place, tw_diag=tw_diag)
    return outs + [prec.numpy(), in_place.numpy()]

  reference = forms(warp_efm.restore)
  ours = forms(lambda: warp_efm.install(solve_where_used=False, fused_product=True))
  for theirs, mine in zip(reference, ours):
    np.testing.assert_allclose(mine, theirs, rtol=1e-5, atol=1e-6 * np.abs(theirs).max())
  # the one-launch product sums as the two-launch k_product form does, to the bit (a chaotic
  # trajectory, such as a turning test's near its failure, then takes the same path under both)
  two_launch = forms(lambda: warp_efm.install(solve_where_used=False, fused_product=False, fused_prec=False))
  assert all(np.array_equal(mine, theirs) for mine, theirs in zip(ours[:2], two_launch[:2]))
  assert np.all(ours[1][1] == 7.0)  # the skipped world is left as it was
  # the dense block's solve couples its dofs: its answer is no Jacobi scaling
  start = next(int(t.adr.numpy()[0]) for t in m.M_tiles if t.size == 8)
  hand = slice(start, start + 8)
  assert not np.allclose(ours[2][:, hand], vec[:, hand] * tw_diag.numpy()[:, hand], rtol=0.1)


def test_articulated_model_steps_as_under_mujoco_warps_forms():
  warp_efm.restore()
  mjm, _, reference, _ = _deformed(ARTICULATED, steps=30, speed=0.05)
  warp_efm.install(fused_product=True)
  _, _, ours, _ = _deformed(ARTICULATED, steps=30, speed=0.05)
  moved = np.abs(reference.qpos.numpy() - mjm.qpos0[None]).max()
  assert moved > 1e-3
  assert np.abs(ours.qpos.numpy() - reference.qpos.numpy()).max() < 1e-4 * moved


class _Tally:
  """PCG iterations per world over a run (warp_efm's diagnostic hook)."""

  def __init__(self):
    self.iterations = np.zeros(NWORLD, int)

  def __call__(self, done):
    self.iterations += ~done.numpy()


def test_worlds_in_contact_step_bit_for_bit_and_skip_the_m_k_solve(monkeypatch):
  warp_efm.restore()
  _, _, reference, fewest_rows = _deformed(ON_FLOOR, steps=30, speed=0.01)
  assert np.all(fewest_rows > 0)  # every world had constraint rows at every step
  tally = _Tally()
  monkeypatch.setattr(warp_efm, "_pcg_tally", tally)
  warp_efm.install(k_product=False, fused_product=False, fused_prec=False)
  _, _, ours, _ = _deformed(ON_FLOOR, steps=30, speed=0.01)
  assert np.array_equal(ours.qpos.numpy(), reference.qpos.numpy())
  assert np.array_equal(ours.qvel.numpy(), reference.qvel.numpy())
  assert np.all(tally.iterations == 0)
  # a world that leaves the floor (rows 0 on some steps) runs the solve again, from its last solution
  _, _, bounced, fewest_rows = _deformed(ON_FLOOR, steps=30)
  assert np.any(fewest_rows == 0) and np.any(tally.iterations > 0)


def test_free_cube_matches_mujoco_warp_in_fewer_pcg_iterations(monkeypatch):
  warp_efm.restore()
  mjm, _, reference, _ = _deformed(FREE, steps=40)
  counts = {}
  for start in ("cold", "warm"):
    tally = _Tally()
    monkeypatch.setattr(warp_efm, "_pcg_tally", tally)
    warp_efm.install()
    if start == "cold":  # the previous step's solution forgotten: MuJoCo Warp's start from 0
      solve = derivative.eff_solve
      monkeypatch.setattr(derivative, "eff_solve", lambda m, d, qacc, qfrc=None: (qacc.zero_(), solve(m, d, qacc, qfrc)))
    _, _, ours, _ = _deformed(FREE, steps=40)
    monkeypatch.undo()
    counts[start] = tally.iterations
    moved = np.abs(reference.qpos.numpy() - mjm.qpos0[None]).max()
    assert moved > 1e-3  # the cube moved and deformed: the runs had solves to differ in
    assert np.abs(ours.qpos.numpy() - reference.qpos.numpy()).max() < 1e-4 * moved
  assert np.all(counts["warm"] < 0.7 * counts["cold"]), counts


def test_install_restore_and_the_backends_default():
  names = ("eff_mul_m", "eff_solve", "eff_prec", "_eff_mul_diag_and_csr")
  original = {name: getattr(derivative, name) for name in names}
  every = dict.fromkeys(warp_efm.FORMS, True)
  warp_efm.install()
  warp_efm.install()
  assert warp_efm.installed() == warp_efm.DEFAULT == dict(every, fused_product=False)
  assert derivative.eff_mul_m.__wrapped__ is original["eff_mul_m"]  # never wrapped twice
  warp_efm.install(k_product=False, fused_product=False, fused_prec=False)
  assert warp_efm.installed() == dict(every, k_product=False, fused_product=False, fused_prec=False)
  warp_efm.install(fused_product=True)
  assert warp_efm.installed() == every
  with pytest.raises(ValueError, match="needs k_product"):
    warp_efm.install(k_product=False, fused_product=True)
  warp_efm.restore()
  assert all(getattr(derivative, name) is value for name, value in original.items())
  warp_efm.reset()
  warp_backend.put_warp_model(mujoco.MjModel.from_xml_string(FREE))
  assert warp_efm.installed() == warp_efm.DEFAULT
  warp_efm.restore()  # a benchmark's baseline: the backend leaves the choice alone
  warp_backend.put_warp_model(mujoco.MjModel.from_xml_string(FREE))
  assert warp_efm.installed() == dict.fromkeys(warp_efm.FORMS, False)
