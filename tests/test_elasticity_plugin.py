"""The C++ plugin inside MuJoCo: total elastic force = an independent co-rotational reference."""

from __future__ import annotations

import copy

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mjdefgrasp import elasticity
from mjdefgrasp.elasticity import constitutive
from mjdefgrasp.errors import InputError
from mjdefgrasp.material import Material

from _elasticity_scenes import compile_model, grid_xml, reference_mesh, vertex_forces_to_qfrc, vertex_qpos_adr

pytestmark = pytest.mark.skipif(not elasticity.is_available(), reason="plugin library not built")

YOUNG = (2e4, 2e9)


def _state(m, rng, *, rotate=True, stretch=0.2, jitter=1.5e-3, invert=False):
  """qpos that rotates, stretches and jitters the grid (optionally inverting a corner tet)."""
  ref = reference_mesh(m).nodes
  rot = Rotation.random(random_state=rng).as_matrix() if rotate else np.eye(3)
  a = rot @ (np.eye(3) + stretch * rng.normal(size=(3, 3)))
  c = ref.mean(0)
  x = (ref - c) @ a.T + c + jitter * rng.normal(size=ref.shape)
  if invert:
    corner = np.argmin(ref.sum(1))
    x[corner] = x[corner] + a @ np.full(3, 0.012)
  q = np.zeros(m.nq)
  q[vertex_qpos_adr(m)] = x - ref  # vertex bodies sit at their reference positions on slides
  return q


def _elastic_qfrc(m, qpos):
  d = mujoco.MjData(m)
  d.qpos[:] = qpos
  mujoco.mj_forward(m, d)
  return d


@pytest.mark.parametrize("young", YOUNG)
@pytest.mark.parametrize("invert", [False, True])
def test_total_elastic_force_equals_corotational_reference(young, invert):
  mat = Material(young=young, poisson=0.3, damping=0.002)
  m = compile_model(grid_xml(mat, gravity=False), mat)
  assert m.nplugin == 1
  rng = np.random.default_rng(7)
  for _ in range(3):
    d = _elastic_qfrc(m, _state(m, rng, invert=invert))  # zero velocity: no damping force
    reference = constitutive.nodal_forces(mat, reference_mesh(m), d.flexvert_xpos)
    expected = vertex_forces_to_qfrc(m, d, reference)
    err = np.abs(d.qfrc_passive - expected).max() / np.abs(expected).max()
    assert err < 1e-8, err


def test_native_force_is_stvk_and_plugin_adds_only_the_difference():
  # Same state, model without the plugin: MuJoCo's own StVK. The difference between the two
  # models is exactly f_corot − f_StVK, and the Rayleigh damping term is left untouched.
  corot = Material(young=2e5, poisson=0.3, damping=0.002)
  stvk = Material(model="stvk", young=2e5, poisson=0.3, damping=0.002)
  m_c = compile_model(grid_xml(corot, gravity=False), corot)
  m_s = compile_model(grid_xml(stvk, gravity=False), stvk)
  assert m_s.nplugin == 0
  rng = np.random.default_rng(3)
  qpos = _state(m_c, rng)
  qvel = 0.05 * rng.normal(size=m_c.nv)
  out = []
  for m in (m_c, m_s):
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = qpos, qvel
    mujoco.mj_forward(m, d)
    out.append(d)
  d_c, d_s = out
  ref = reference_mesh(m_s)
  f_stvk = vertex_forces_to_qfrc(m_s, d_s, constitutive.nodal_forces(stvk, ref, d_s.flexvert_xpos))
  f_corot = vertex_forces_to_qfrc(m_c, d_c, constitutive.nodal_forces(corot, ref, d_c.flexvert_xpos))
  scale = np.abs(f_corot).max()
  assert np.abs(d_s.qfrc_spring - f_stvk).max() < 1e-9 * scale  # native = continuum StVK
  assert np.abs((d_c.qfrc_passive - d_s.qfrc_passive) - (f_corot - f_stvk)).max() < 1e-9 * scale
  assert np.abs(d_c.qfrc_damper - d_s.qfrc_damper).max() == 0.0


@pytest.mark.parametrize("young", YOUNG)
def test_rigid_motion_gives_zero_plugin_force(young):
  mat = Material(young=young, poisson=0.3, damping=0.0)
  m = compile_model(grid_xml(mat, gravity=False), mat)
  rng = np.random.default_rng(11)
  ref = reference_mesh(m).nodes
  scale = young * 0.01**2 * 0.01  # force of 1 % strain on a 1 cm cell [N]
  for _ in range(3):
    rot = Rotation.random(random_state=rng).as_matrix()
    x = (ref - ref.mean(0)) @ rot.T + ref.mean(0) + rng.normal(scale=0.05, size=3)
    q = np.zeros(m.nq)
    q[vertex_qpos_adr(m)] = x - ref
    d = _elastic_qfrc(m, q)
    assert np.abs(d.qfrc_passive).max() < 1e-9 * scale


def test_plugin_force_is_energy_gradient_in_mujoco():
  # −∂U/∂qpos by central differences of the co-rotational energy of MuJoCo's vertex positions.
  mat = Material(young=2e6, poisson=0.35, damping=0.0)
  m = compile_model(grid_xml(mat, gravity=False), mat)
  rng = np.random.default_rng(5)
  q0 = _state(m, rng, invert=True)
  d = _elastic_qfrc(m, q0)
  ref = constitutive.reference_shape(reference_mesh(m))
  energy = lambda q: constitutive.strain_energy(mat, ref, _elastic_qfrc(m, q).flexvert_xpos)
  h = 1e-7
  fd = np.array([-(energy(q0 + h * e) - energy(q0 - h * e)) / (2 * h) for e in np.eye(m.nq)])
  err = np.abs(d.qfrc_passive - fd).max() / np.abs(fd).max()
  assert err < 1e-5, err


def test_full_force_without_native_elasticity():
  # <elasticity young="0">: no native StVK, so the plugin adds the whole co-rotational force.
  mat = Material(young=2e5, poisson=0.3, damping=0.0)
  xml = grid_xml(mat, gravity=False).replace('young="200000.0"', 'young="0"', 1)
  m = mujoco.MjModel.from_xml_string(xml)
  rng = np.random.default_rng(2)
  d = _elastic_qfrc(m, _state(m, rng))
  expected = vertex_forces_to_qfrc(m, d, constitutive.nodal_forces(mat, reference_mesh(m), d.flexvert_xpos))
  assert np.abs(d.qfrc_passive - expected).max() < 1e-8 * np.abs(expected).max()


def test_registration_is_idempotent_and_config_is_checked():
  elasticity.ensure_registered()
  elasticity.ensure_registered()
  assert mujoco.mj_version() > 0
  mat = Material(young=2e5)
  bad = grid_xml(mat).replace('value="object"', 'value="nope"')
  with pytest.raises(ValueError, match="init failed"):
    mujoco.MjModel.from_xml_string(bad)


def test_material_selection():
  for model in ("stvk", "neohookean"):
    mat = Material(model=model, young=2e5)
    assert elasticity.extension_xml(mat, flex_name="object") == ""
    assert elasticity.flexcomp_children_xml(mat, flex_name="object") == ""
  spec = mujoco.MjSpec.from_string(grid_xml(Material(model="neohookean")))
  elasticity.apply_to_spec(spec, Material(model="neohookean"), flex_name="object")
  assert spec.flexes[0].elastic3d == 1
  with pytest.raises(InputError):
    elasticity.apply_to_spec(spec, Material(model="neohookean"), flex_name="missing")


@pytest.mark.parametrize("invert", [False, True])
def test_warm_started_rotation_matches_reference_along_a_trajectory(invert):
  # One MjData through a smooth motion: after the first (cold) evaluation the polar rotation
  # comes from Newton steps warm-started at the previous one; a large jump and a reset must
  # still give the exact force.
  mat = Material(young=2e6, poisson=0.3, damping=0.0)
  m = compile_model(grid_xml(mat, gravity=False), mat)
  ref = reference_mesh(m).nodes
  centre = ref.mean(0)
  rng = np.random.default_rng(13)
  axis = rng.normal(size=3)
  stretch = np.eye(3) + 0.15 * rng.normal(size=(3, 3))
  jitter = 1e-3 * rng.normal(size=ref.shape)
  if invert:
    jitter[np.argmin(ref.sum(1))] += stretch @ np.full(3, 0.012)
  adr = vertex_qpos_adr(m)
  d = mujoco.MjData(m)

  def check(angle):
    rot = Rotation.from_rotvec(angle * axis / np.linalg.norm(axis)).as_matrix()
    x = (ref - centre) @ (rot @ stretch).T + centre + jitter
    d.qpos[:] = 0
    d.qpos[adr] = x - ref
    mujoco.mj_forward(m, d)
    expected = vertex_forces_to_qfrc(m, d, constitutive.nodal_forces(mat, reference_mesh(m), d.flexvert_xpos))
    assert np.abs(d.qfrc_passive - expected).max() < 1e-9 * np.abs(expected).max()

  nelem = m.nflexelem
  check(1.0)  # cold: the identity warm start is a radian away
  first = elasticity.plugin_stats(d)
  for angle in np.linspace(1.0, 1.2, 21)[1:]:  # 0.01 rad per evaluation
    check(angle)
  smooth = elasticity.plugin_stats(d)
  assert smooth.calls - first.calls == 20
  assert smooth.fallbacks == first.fallbacks  # Newton handled every warm-started element
  assert (smooth.newton_iterations - first.newton_iterations) / (20 * nelem) <= 3.0
  check(-2.0)  # a 3.2 rad jump
  mujoco.mj_resetData(m, d)  # resets the warm start to the identity, which is exact at qpos0
  before = elasticity.plugin_stats(d)
  mujoco.mj_forward(m, d)
  after = elasticity.plugin_stats(d)
  assert after.fallbacks == before.fallbacks
  assert after.newton_iterations - before.newton_iterations == nelem
  assert np.abs(d.qfrc_passive).max() < 1e-9 * mat.young * 0.01**2 * 0.01  # 1e-9 of 1 % strain
  check(-2.0)


def test_compute_runs_once_per_step_and_copies_keep_the_warm_start():
  mat = Material(young=2e5, poisson=0.3, damping=0.002)
  m = compile_model(grid_xml(mat), mat)
  d = mujoco.MjData(m)
  for _ in range(20):
    mujoco.mj_step(m, d)
  assert elasticity.plugin_stats(d).calls == 20
  twin = copy.copy(d)  # mj_copyData: the plugin's copy() carries the cached rotations
  mujoco.mj_step(m, d)
  mujoco.mj_step(m, twin)
  np.testing.assert_array_equal(d.qpos, twin.qpos)
  with pytest.raises(InputError):
    elasticity.plugin_stats(d, instance=1)
