"""Box vs convex-polytope test against an exact LP feasibility reference, and the hand boxes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh
from scipy.optimize import linprog
from scipy.spatial import ConvexHull

from mjdefgrasp.grasps import rotation
from mjdefgrasp.grasps.collision import ConvexPolytope, boxes_intersect
from mjdefgrasp.grasps.hand_boxes import HandBox, hand_boxes
from mjdefgrasp.hand.geometry import FRANKA


def _lp_overlap(equations: np.ndarray, centre: np.ndarray, rot: np.ndarray, half: np.ndarray) -> bool:
  """Is there a point x with A x + b <= 0 (hull) and |R^T (x - c)| <= h (box)?"""
  a_ub = np.vstack([equations[:, :3], rot.T, -rot.T])
  b_ub = np.concatenate([-equations[:, 3], half + rot.T @ centre, half - rot.T @ centre])
  res = linprog(np.zeros(3), A_ub=a_ub, b_ub=b_ub, bounds=[(None, None)] * 3, method="highs")
  return res.status == 0


def _random_boxes(rng, n, spread):
  rot = rotation.quat_to_matrix(rotation.quat_canonical(rng.normal(size=(n, 4))))
  half = rng.uniform(0.05, 1.0, size=(n, 3)) * rng.uniform(0.1, 1.0, size=(n, 1))
  return rng.normal(size=(n, 3)) * spread, rot, half


@pytest.mark.parametrize("seed", range(6))
def test_matches_lp_on_random_polytopes(seed):
  rng = np.random.default_rng(seed)
  points = rng.normal(size=(int(rng.integers(5, 40)), 3)) * rng.uniform(0.2, 1.0, size=3)
  poly = ConvexPolytope.from_points(points)
  equations = ConvexHull(points).equations
  centres, rot, half = _random_boxes(rng, 300, 1.5)
  got = boxes_intersect(poly, centres, rot, half)
  ref = np.array([_lp_overlap(equations, c, r, h) for c, r, h in zip(centres, rot, half)])
  # Both outcomes must occur, or the comparison says little.
  assert 0.05 < ref.mean() < 0.95
  np.testing.assert_array_equal(got, ref)


def test_edge_edge_axes_matter():
  # Two boxes crossed edge to edge: only an edge-edge axis separates them.
  poly = ConvexPolytope.from_points(trimesh.creation.box(extents=(1, 1, 1)).vertices)
  rot = rotation.quat_to_matrix(rotation.quat_canonical(np.array([0.924, 0.383, 0.0, 0.0])))
  tilt = rotation.quat_to_matrix(rotation.quat_canonical(np.array([0.924, 0.0, 0.383, 0.0])))
  rot = tilt @ rot
  half = np.array([0.5, 0.5, 0.5])
  # Slide the rotated box along the diagonal direction until the LP says they just separate.
  direction = np.array([1.0, 1.0, 0.0]) / np.sqrt(2)
  equations = ConvexHull(poly.vertices).equations
  dists = np.linspace(0.8, 1.6, 81)
  ref = np.array([_lp_overlap(equations, d * direction, rot, half) for d in dists])
  got = boxes_intersect(poly, dists[:, None] * direction, np.broadcast_to(rot, (81, 3, 3)),
                        np.broadcast_to(half, (81, 3)))
  np.testing.assert_array_equal(got, ref)
  assert ref.any() and not ref.all()
  # Without the edge-edge axes the same boxes would be reported as overlapping.
  faces_only = dataclasses.replace(poly, edge_dirs=np.zeros((0, 3)), edge_points=np.zeros((0, 3)),
                                   edge_normals=np.zeros((0, 2, 3)))
  loose = boxes_intersect(faces_only, dists[:, None] * direction, np.broadcast_to(rot, (81, 3, 3)),
                          np.broadcast_to(half, (81, 3)))
  assert loose.sum() > got.sum()


def test_icosphere_hull_matches_sphere_distance():
  radius = 0.03
  sphere = trimesh.creation.icosphere(subdivisions=3, radius=radius)
  poly = ConvexPolytope.from_points(sphere.vertices)
  rng = np.random.default_rng(7)
  centres, rot, half = _random_boxes(rng, 2000, 0.05)
  half *= 0.03
  local = np.einsum("bji,bj->bi", rot, -centres)  # sphere centre in each box frame
  dist = np.linalg.norm(local - np.clip(local, -half, half), axis=1)
  got = boxes_intersect(poly, centres, rot, half)
  # The inscribed polyhedron lies within 0.2 % of the radius of the sphere.
  clear = (dist > radius) | (dist < 0.998 * radius)
  np.testing.assert_array_equal(got[clear], dist[clear] < radius)


def test_hand_boxes_geometry():
  g = FRANKA
  half_width = np.array([0.01, 0.03])
  centres, half = hand_boxes(g, half_width, clearance=0.0, sweep=False)
  lo, hi = centres - half, centres + half
  # Pads' contact faces at ±half_width, pad centre height at pad_centre_z.
  np.testing.assert_allclose(lo[:, HandBox.PAD_POS, 0], half_width)
  np.testing.assert_allclose(hi[:, HandBox.PAD_NEG, 0], -half_width)
  np.testing.assert_allclose(centres[:, HandBox.PAD_POS, 2], g.pad_centre_z)
  np.testing.assert_allclose(hi[:, HandBox.PAD_POS, 2], g.distal_edge_z)
  np.testing.assert_allclose(hi[:, HandBox.PAD_POS, 0] - lo[:, HandBox.PAD_POS, 0], g.pad_thickness)
  np.testing.assert_allclose(lo[:, HandBox.FINGER_POS, 0], half_width + g.pad_thickness)
  np.testing.assert_allclose(lo[:, HandBox.FINGER_POS, 2], g.finger_base_z)
  np.testing.assert_allclose(hi[:, HandBox.PALM, 2], g.finger_base_z)
  np.testing.assert_allclose(lo[:, HandBox.PALM, 2], 0.0)
  # Sweep: the fingers' boxes reach out to the fully open position.
  centres, half = hand_boxes(g, half_width, clearance=0.0, sweep=True)
  hi = centres + half
  np.testing.assert_allclose(hi[:, HandBox.PAD_POS, 0], g.max_travel + g.pad_thickness)
  np.testing.assert_allclose(hi[:, HandBox.FINGER_POS, 0],
                             g.max_travel + g.pad_thickness + g.finger_thickness)
  np.testing.assert_allclose((centres - half)[:, HandBox.PAD_POS, 0], half_width)
