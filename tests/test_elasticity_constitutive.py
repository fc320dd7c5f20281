"""NumPy constitutive models: rigid invariance, forces = −∂U/∂x, analytic stresses."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mjdefgrasp.elasticity import constitutive
from mjdefgrasp.errors import InputError
from mjdefgrasp.material import Material
from mjdefgrasp.tetra.tetmesh import TetMesh

MODELS = ("corotational", "stvk", "neohookean")
YOUNG = 2e5
POISSON = 0.3


def _cube_mesh() -> TetMesh:
  """A unit-spacing 2x2x2-cell grid (27 nodes, 48 tets), 1 cm cells."""
  g = np.arange(3) * 0.01
  nodes = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
  idx = np.arange(27).reshape(3, 3, 3)
  tets = []
  # 6 tets per cube around the main diagonal (Kuhn triangulation)
  for i in range(2):
    for j in range(2):
      for k in range(2):
        c = lambda a, b, cc: idx[i + a, j + b, k + cc]
        for p in ([1, 0, 0], [0, 1, 0], [0, 0, 1]):
          for q in ([1, 0, 0], [0, 1, 0], [0, 0, 1]):
            if p == q:
              continue
            s1 = np.array(p)
            s2 = s1 + np.array(q)
            tets.append([c(0, 0, 0), c(*s1), c(*s2), c(1, 1, 1)])
  tets = np.array(tets)
  from mjdefgrasp.tetra.tetmesh import oriented

  return TetMesh(nodes, oriented(nodes, tets))


def _material(model: str) -> Material:
  return Material(model=model, young=YOUNG, poisson=POISSON)


@pytest.mark.parametrize("model", MODELS)
def test_rigid_motion_gives_zero_force_stress_energy(model):
  mesh = _cube_mesh()
  rng = np.random.default_rng(0)
  rot = Rotation.random(4, random_state=rng).as_matrix()
  x = np.einsum("wij,nj->wni", rot, mesh.nodes) + rng.normal(size=(4, 1, 3))
  mat = _material(model)
  forces = constitutive.nodal_forces(mat, mesh, x)
  state = constitutive.element_stress(mat, mesh, x)
  scale = YOUNG * 0.01**2  # force of unit strain on a 1 cm cell [N]
  assert forces.shape == x.shape
  assert np.abs(forces).max() < 1e-9 * scale
  assert np.abs(state.cauchy).max() < 1e-9 * YOUNG
  assert np.abs(state.von_mises).max() < 1e-9 * YOUNG
  assert np.abs(state.strain_energy).max() < 1e-12 * YOUNG * mesh.volume
  assert state.strain_energy.shape == (4,)


def _random_deformation(mesh: TetMesh, rng, *, invert: bool) -> np.ndarray:
  a = np.eye(3) + 0.25 * rng.normal(size=(3, 3))
  x = mesh.nodes @ a.T + 0.0015 * rng.normal(size=mesh.nodes.shape)
  if invert:
    # push one corner node through the opposite face of its only element
    x[0] = x[0] + np.array([0.012, 0.012, 0.012])
  return x


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("invert", [False, True])
def test_forces_are_minus_energy_gradient(model, invert):
  mesh = _cube_mesh()
  rng = np.random.default_rng(1 + invert)
  x = _random_deformation(mesh, rng, invert=invert)
  shape = constitutive.reference_shape(mesh)
  if invert:
    det = np.linalg.det(constitutive.deformation_gradient(shape, x))
    assert (det < 0).any(), "the test state must contain an inverted element"
  mat = _material(model)
  forces = constitutive.nodal_forces(mat, shape, x)
  h = 1e-7
  fd = np.zeros_like(x)
  for n in range(x.shape[0]):
    for i in range(3):
      xp, xm = x.copy(), x.copy()
      xp[n, i] += h
      xm[n, i] -= h
      fd[n, i] = -(constitutive.strain_energy(mat, shape, xp) - constitutive.strain_energy(mat, shape, xm)) / (2 * h)
  err = np.abs(forces - fd).max() / np.abs(forces).max()
  assert err < 1e-5, err


def test_polar_rotation_is_proper_and_inversion_safe():
  rng = np.random.default_rng(3)
  f = rng.normal(size=(200, 3, 3))
  r = constitutive.polar_rotation(f)
  assert np.allclose(r @ np.swapaxes(r, -1, -2), np.eye(3), atol=1e-12)
  assert np.allclose(np.linalg.det(r), 1.0)
  s = np.swapaxes(r, -1, -2) @ f
  assert np.allclose(s, np.swapaxes(s, -1, -2), atol=1e-10)  # F = R S with S symmetric
  # a reflection is "rotation identity with one negative stretch"
  assert np.allclose(constitutive.polar_rotation(np.diag([1.0, 1.0, -0.5])), np.eye(3))


def test_uniaxial_stress_analytic():
  # F = diag(a, a, λ) with a = 1 − ν(λ − 1): the co-rotational lateral stress vanishes and
  # P_zz = E(λ − 1); Cauchy σ_zz = P_zz λ / (a² λ) and von Mises = |σ_zz|.
  lam = 0.9
  a = 1 - POISSON * (lam - 1)
  f = np.diag([a, a, lam])[None]
  mat = _material("corotational")
  p = constitutive.first_piola("corotational", f, mat.lame_mu, mat.lame_lambda)
  assert np.allclose(p[0], np.diag([0, 0, YOUNG * (lam - 1)]), atol=1e-9 * YOUNG)
  sigma = constitutive.cauchy_stress(p, f)
  assert np.isclose(sigma[0, 2, 2], YOUNG * (lam - 1) / a**2)
  assert np.isclose(constitutive.von_mises(sigma)[0], abs(sigma[0, 2, 2]))
  # StVK: E_a = −ν E_z, S_zz = E E_z, P_zz = λ S_zz
  a = np.sqrt(1 - POISSON * (lam**2 - 1))
  f = np.diag([a, a, lam])[None]
  p = constitutive.first_piola("stvk", f, mat.lame_mu, mat.lame_lambda)
  assert np.allclose(p[0], np.diag([0, 0, YOUNG * lam * (lam**2 - 1) / 2]), atol=1e-9 * YOUNG)


@pytest.mark.parametrize("model", MODELS)
def test_small_strain_limit_is_linear_elasticity(model):
  eps = 1e-6 * np.array([[1.0, 0.3, -0.2], [0.3, -0.5, 0.1], [-0.2, 0.1, 0.7]])
  mat = _material(model)
  p = constitutive.first_piola(model, (np.eye(3) + eps)[None], mat.lame_mu, mat.lame_lambda)[0]
  linear = 2 * mat.lame_mu * eps + mat.lame_lambda * np.trace(eps) * np.eye(3)
  assert np.allclose(p, linear, rtol=1e-4, atol=1e-5 * np.abs(linear).max())


def test_world_axis_and_inverted_cauchy():
  mesh = _cube_mesh()
  rng = np.random.default_rng(4)
  x = np.stack([_random_deformation(mesh, rng, invert=False), _random_deformation(mesh, rng, invert=True)])
  mat = _material("corotational")
  batched = constitutive.element_stress(mat, mesh, x)
  for w in range(2):
    single = constitutive.element_stress(mat, mesh, x[w])
    assert np.allclose(batched.energy_density[w], single.energy_density)
    assert np.isclose(batched.strain_energy[w], single.strain_energy)
  inverted = np.linalg.det(batched.deformation_gradient[1]) <= 0
  assert np.isnan(batched.cauchy[1][inverted]).all()
  assert np.isfinite(batched.energy_density).all()


def test_rigid_material_and_degenerate_reference_raise():
  mesh = _cube_mesh()
  with pytest.raises(InputError):
    constitutive.strain_energy(Material(model="rigid"), mesh, mesh.nodes)
  flat = TetMesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.0]]), np.array([[0, 1, 2, 3]]))
  with pytest.raises(InputError):
    constitutive.reference_shape(flat)
