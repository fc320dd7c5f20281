"""Metrics and features on analytic states."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mjdefgrasp.material import ElasticModel, Material
from mjdefgrasp.mesh.source import load_object
from mjdefgrasp.metrics.deformation import best_rigid_transform, deformation_field, max_deformation
from mjdefgrasp.metrics.features import grasp_features, gravity_alignment
from mjdefgrasp.metrics.stress import stress_summary


@pytest.fixture(scope="module")
def prism():
  return load_object("prism").tet


def test_deformation_is_zero_for_any_rigid_motion(prism):
  rng = np.random.default_rng(3)
  for _ in range(5):
    rotation = Rotation.random(random_state=rng).as_matrix()
    moved = prism.nodes @ rotation.T + rng.normal(size=3)
    assert max_deformation(prism.nodes, moved) < 1e-12


def test_reflection_is_not_a_rigid_motion(prism):
  mirrored = prism.nodes * np.array([-1.0, 1.0, 1.0])
  rotation, _ = best_rigid_transform(prism.nodes, mirrored)
  assert np.linalg.det(rotation) == pytest.approx(1.0)
  assert max_deformation(prism.nodes, mirrored) > 0.01


def test_deformation_of_a_uniform_stretch_is_exact():
  # A lattice centred on the origin has a diagonal second moment, so under a stretch along x the
  # best rigid fit is the identity and each node's deformation is exactly its displacement.
  axis = np.linspace(-0.05, 0.05, 5)
  nodes = np.stack(np.meshgrid(axis, 0.6 * axis, 0.4 * axis, indexing="ij"), axis=-1).reshape(-1, 3)
  strain = 0.02
  stretched = nodes * np.array([1 + strain, 1.0, 1.0])
  field = deformation_field(nodes, stretched)
  np.testing.assert_allclose(field, stretched - nodes, atol=1e-14)
  assert max_deformation(nodes, stretched) == pytest.approx(strain * np.abs(nodes[:, 0]).max(), rel=1e-12)
  # and the same after an arbitrary rigid motion of the stretched state
  rotation = Rotation.from_euler("xyz", [0.3, -1.1, 2.0]).as_matrix()
  moved = stretched @ rotation.T + np.array([0.1, -0.2, 0.3])
  assert max_deformation(nodes, moved) == pytest.approx(strain * np.abs(nodes[:, 0]).max(), rel=1e-9)


@pytest.mark.parametrize("model", [ElasticModel.COROTATIONAL, ElasticModel.STVK])
def test_uniaxial_stretch_stress_and_energy_are_exact(prism, model):
  # F = diag(1 + ε, 1, 1) on every element (homogeneous deformation of the whole mesh).
  material = Material(model=model, young=2e6, poisson=0.3)
  mu, lam = material.lame_mu, material.lame_lambda
  eps = 0.01
  stretched = prism.nodes * np.array([1 + eps, 1.0, 1.0])
  summary = stress_summary(material, prism, stretched)
  if model is ElasticModel.COROTATIONAL:
    # P = 2μ(F − I) + λ tr(F − I) I; σ = P Fᵀ / J
    p = np.diag([2 * mu * eps + lam * eps, lam * eps, lam * eps])
    psi = mu * eps**2 + 0.5 * lam * eps**2
  else:
    e = 0.5 * ((1 + eps) ** 2 - 1)
    s = np.diag([2 * mu * e + lam * e, lam * e, lam * e])
    p = np.diag([1 + eps, 1, 1]) @ s
    psi = mu * e**2 + 0.5 * lam * e**2
  sigma = p @ np.diag([1 + eps, 1, 1]) / (1 + eps)
  von_mises = abs(sigma[0, 0] - sigma[1, 1])  # σ_yy = σ_zz, no shear
  np.testing.assert_allclose(summary.von_mises, von_mises, rtol=1e-9)
  assert summary.stress_max == pytest.approx(von_mises, rel=1e-9)
  assert summary.strain_energy == pytest.approx(psi * prism.volume, rel=1e-9)


def test_rigid_motion_has_no_stress(prism):
  material = Material(young=2e9)
  rotation = Rotation.from_rotvec([0.4, 0.2, -1.3]).as_matrix()
  summary = stress_summary(material, prism, prism.nodes @ rotation.T + 0.5)
  assert summary.stress_max < 1e-3  # [Pa], round-off of a 2e9 Pa material
  assert abs(summary.strain_energy) < 1e-15


def test_grav_align():
  assert gravity_alignment(np.array([1.0, 0.0, 0.0])) == pytest.approx(np.pi / 2)
  assert gravity_alignment(np.array([0.0, 0.6, -0.8 * 0])) == pytest.approx(np.pi / 2)
  assert gravity_alignment(np.array([0.0, 0.0, -1.0])) == pytest.approx(0.0)
  assert gravity_alignment(np.array([1.0, 0.0, 1.0])) == pytest.approx(np.pi / 4)


def test_features_of_a_symmetric_grasp():
  # Closing axis along world y, approach down; patches centred 1 cm below the COM height.
  rotation = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
  left = np.array([[0.0, 0.015, -0.01], [0.002, 0.015, -0.012]])
  right = np.array([[0.0, -0.015, -0.01], [0.002, -0.015, -0.012], [0.001, -0.015, -0.011]])
  distal = np.array([[0.001, 0.015, -0.02], [0.001, -0.015, -0.02]])
  features = grasp_features(
    contact_points=[left, right],
    object_com=np.zeros(3),
    hand_rotation=rotation,
    distal_edge_centres=distal,
    contact_separation=0.031,
    separation=0.030,
  )
  row = features.as_row()
  centre_l, centre_r = left.mean(axis=0), right.mean(axis=0)
  assert row["pure_dist"] == pytest.approx(0.5 * (np.linalg.norm(centre_l) + np.linalg.norm(centre_r)))
  # perpendicular distance drops the closing-axis (y) component
  assert features.perp_dist == pytest.approx([np.linalg.norm(centre_l[[0, 2]]), np.linalg.norm(centre_r[[0, 2]])])
  assert row["num_contacts"] == 2.5
  # edge distance drops the finger-width (x, the hand's y axis) component
  assert features.edge_dist == pytest.approx([abs(centre_l[2] + 0.02), abs(centre_r[2] + 0.02)])
  assert row["squeeze_dist"] == pytest.approx(0.001)
  assert row["gripper_sep"] == pytest.approx(0.030)
  assert row["grav_align"] == pytest.approx(np.pi / 2)
