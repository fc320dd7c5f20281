"""MuJoCo Warp (Warp's CPU device) with the co-rotational callback matches the C plugin."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from mjdefgrasp import elasticity
from mjdefgrasp.material import Material

from _elasticity_scenes import compile_model, grid_xml

wp = pytest.importorskip("warp")
mjw = pytest.importorskip("mujoco_warp")
pytestmark = pytest.mark.skipif(not elasticity.is_available(), reason="plugin library not built")

FLOAT32_RTOL = 1e-5  # relative to the largest force: float32 eps × a few operations


def _passive(mw, dw):
  mjw.kinematics(mw, dw)
  mjw.flex(mw, dw)
  mjw.passive(mw, dw)
  return dw.qfrc_passive.numpy()


def test_warp_matches_c_plugin_per_vertex():
  from mjdefgrasp.elasticity import warp_passive

  wp.set_device("cpu")
  mat = Material(young=2e5, poisson=0.3, damping=0.002)
  xml = grid_xml(mat, count=2, gravity=False)
  m_c = compile_model(xml, mat)  # MuJoCo C with the plugin
  spec = mujoco.MjSpec.from_string(xml)
  bindings = warp_passive.strip_for_warp(spec)
  assert [b.flex_name for b in bindings] == ["object"]
  m_s = spec.compile()  # the same file with the C plugin removed
  assert m_s.nplugin == 0

  rng = np.random.default_rng(1)
  nworld = 2
  qpos = rng.normal(scale=2e-3, size=(nworld, m_c.nq))
  c_plugin, c_total = [], []
  for w in range(nworld):
    d_c, d_s = mujoco.MjData(m_c), mujoco.MjData(m_s)
    d_c.qpos[:] = d_s.qpos[:] = qpos[w]
    mujoco.mj_forward(m_c, d_c)
    mujoco.mj_forward(m_s, d_s)
    c_plugin.append(d_c.qfrc_passive - d_s.qfrc_passive)
    c_total.append(d_c.qfrc_passive.copy())
  c_plugin, c_total = np.array(c_plugin), np.array(c_total)

  mw_native = mjw.put_model(m_s)
  mw = mjw.put_model(m_s)
  warp_passive.install_warp_passive(mw, m_s, bindings[0].material(), flex_name="object")
  d0 = mujoco.MjData(m_s)
  dw = mjw.put_data(m_s, d0, nworld=nworld)
  dw_native = mjw.put_data(m_s, d0, nworld=nworld)
  dw.qpos.assign(qpos.astype(np.float32))
  dw_native.qpos.assign(qpos.astype(np.float32))
  total = _passive(mw, dw)
  native = _passive(mw_native, dw_native)
  scale = np.abs(c_total).max()
  assert np.abs((total - native) - c_plugin).max() < FLOAT32_RTOL * scale  # the callback alone
  assert np.abs(total - c_total).max() < FLOAT32_RTOL * scale  # native StVK + callback
