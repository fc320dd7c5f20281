"""Antipodal sampler: friction cones recomputed from the mesh, jaw reach, hand collisions checked
against analytic shapes, determinism, spread, and the second-normal check that DefGraspSim lacked."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from scipy.optimize import linprog

from mjdefgrasp.errors import InputError
from mjdefgrasp.grasps.collision import ConvexPolytope, boxes_intersect
from mjdefgrasp.grasps.hand_boxes import NUM_BOXES, hand_boxes
from mjdefgrasp.grasps.sampler import SamplerConfig, sample_antipodal
from mjdefgrasp.hand.geometry import FRANKA

FRICTION = 0.7
BOX_HALF = np.array([0.02, 0.04, 0.02])
SPHERE_RADIUS = 0.03
CAPSULE_RADIUS, CAPSULE_HEIGHT = 0.02, 0.03  # height: distance between the hemisphere centres
# The sampler promises: hand boxes grown by its clearance, pads that far outside the contacts, miss
# the object. (A flat pad tilted within the friction cone cuts a curved surface near the contact, so
# with no clearance at all the pads would overlap sphere and capsule.) The analytic shapes stand
# out of their faceted meshes by the sagitta, < 0.03 mm here: that much overlap is allowed.
CHECK_GAP = SamplerConfig().clearance
SAGITTA = 1e-4


def _box():
  return trimesh.creation.box(extents=2 * BOX_HALF)


def _sphere():
  return trimesh.creation.icosphere(subdivisions=3, radius=SPHERE_RADIUS)


def _capsule():
  return trimesh.creation.capsule(height=CAPSULE_HEIGHT, radius=CAPSULE_RADIUS)


SHAPES = {"box": _box, "sphere": _sphere, "capsule": _capsule}


@pytest.fixture(scope="module")
def sampled():
  out = {}
  for name, make in SHAPES.items():
    mesh = make()
    out[name] = (mesh, sample_antipodal(mesh, friction=FRICTION, rng=np.random.default_rng(0)))
  return out


@pytest.mark.parametrize("name", SHAPES)
def test_count_width_and_frame(sampled, name):
  mesh, grasps = sampled[name]
  assert len(grasps) == 50
  p0, p1 = grasps.contact_points[:, 0], grasps.contact_points[:, 1]
  width = np.linalg.norm(p1 - p0, axis=1)
  np.testing.assert_allclose(grasps.jaw_width, width, rtol=1e-12)
  assert np.all(width <= 2 * FRANKA.max_travel)
  # +x is the contact line, from the -x contact to the +x one.
  np.testing.assert_allclose(grasps.closing_axis, (p1 - p0) / width[:, None], atol=1e-9)
  # The contact midpoint sits at the pad centre: palm + pad_centre_z along the approach axis.
  mid = 0.5 * (p0 + p1)
  np.testing.assert_allclose(grasps.positions + FRANKA.pad_centre_z * grasps.approach_axis, mid,
                             atol=1e-12)
  # Both contacts lie on the surface.
  _, dist, _ = trimesh.proximity.closest_point(mesh, grasps.contact_points.reshape(-1, 3))
  assert np.all(dist < 1e-9)


@pytest.mark.parametrize("name", SHAPES)
def test_both_normals_inside_friction_cone(sampled, name):
  mesh, grasps = sampled[name]
  _assert_antipodal(mesh, grasps, FRICTION)


def _assert_antipodal(mesh, grasps, friction):
  points = grasps.contact_points.reshape(-1, 3)
  _, _, face = trimesh.proximity.closest_point(mesh, points)
  normals = mesh.face_normals[face].reshape(-1, 2, 3)
  line = grasps.closing_axis
  # Pad 0 pushes along +x into the surface with outward normal n0, pad 1 along -x against n1.
  angle0 = np.arccos(np.clip(-np.einsum("ij,ij->i", line, normals[:, 0]), -1, 1))
  angle1 = np.arccos(np.clip(np.einsum("ij,ij->i", line, normals[:, 1]), -1, 1))
  limit = math.atan(friction) + 1e-9
  assert np.all(angle0 <= limit)
  assert np.all(angle1 <= limit)


def _world_boxes(grasps, sweep):
  centres, half = hand_boxes(FRANKA, 0.5 * grasps.jaw_width, clearance=CHECK_GAP, sweep=sweep)
  rot = grasps.rotations
  centres = np.einsum("nij,nkj->nki", rot, centres) + grasps.positions[:, None]
  return centres.reshape(-1, 3), np.repeat(rot, NUM_BOXES, axis=0), half.reshape(-1, 3)


def _box_point_distance(centres, rot, half, point):
  local = np.einsum("bji,bj->bi", rot, point - centres)
  return np.linalg.norm(local - np.clip(local, -half, half), axis=-1)


@pytest.mark.parametrize("sweep", [False, True])
def test_sphere_hand_clear_of_object(sampled, sweep):
  _, grasps = sampled["sphere"]
  centres, rot, half = _world_boxes(grasps, sweep)
  assert np.all(_box_point_distance(centres, rot, half, np.zeros(3)) > SPHERE_RADIUS - SAGITTA)


@pytest.mark.parametrize("sweep", [False, True])
def test_capsule_hand_clear_of_object(sampled, sweep):
  _, grasps = sampled["capsule"]
  centres, rot, half = _world_boxes(grasps, sweep)
  # Distance from a box to the axis segment is convex along the segment: dense samples suffice.
  axis = np.linspace(0.0, CAPSULE_HEIGHT, 601)
  segment = np.stack([np.zeros_like(axis), np.zeros_like(axis), axis - 0.5 * CAPSULE_HEIGHT], 1)
  dist = np.min([_box_point_distance(centres, rot, half, p) for p in segment], axis=0)
  assert np.all(dist > CAPSULE_RADIUS - SAGITTA)


@pytest.mark.parametrize("sweep", [False, True])
def test_box_hand_clear_of_object(sampled, sweep):
  _, grasps = sampled["box"]
  centres, rot, half = _world_boxes(grasps, sweep)
  for c, r, h in zip(centres, rot, half):
    # LP: a point inside both the object box and the hand box?
    res = linprog(np.zeros(3), A_ub=np.vstack([r.T, -r.T]),
                  b_ub=np.concatenate([h + r.T @ c, h - r.T @ c]),
                  bounds=[(-b, b) for b in BOX_HALF], method="highs")
    assert res.status == 2  # infeasible


def test_same_seed_same_grasps_other_seed_differs(sampled):
  mesh, grasps = sampled["box"]
  again = sample_antipodal(mesh, friction=FRICTION, rng=np.random.default_rng(0))
  np.testing.assert_array_equal(again.poses, grasps.poses)
  other = sample_antipodal(mesh, friction=FRICTION, rng=np.random.default_rng(1))
  assert not np.allclose(other.poses, grasps.poses)


def test_box_grasps_spread_over_graspable_faces(sampled):
  _, grasps = sampled["box"]
  points = grasps.contact_points.reshape(-1, 3)
  on = np.abs(np.abs(points) - BOX_HALF) < 1e-9  # (n, 3): which face planes each point lies on
  # The 8 cm faces-apart pair (±y) is out of the 8 cm jaw's reach minus its margin.
  assert not on[:, 1].any()
  cells = set()
  for p, face in zip(points, on):
    k = int(np.argmax(face))
    others = [j for j in range(3) if j != k]
    # Cells of 2 cm × 2 cm on each face.
    idx = np.minimum(((p[others] + BOX_HALF[others]) // 0.02).astype(int), 3)
    cells.add((k, int(np.sign(p[k])), *idx))
  faces = {(c[0], c[1]) for c in cells}
  assert faces == {(0, -1), (0, 1), (2, -1), (2, 1)}
  assert len(cells) >= 0.75 * 4 * 8  # 4 faces of 2 × 4 cells


def _right_trapezoid_prism(tilt_deg: float) -> trimesh.Trimesh:
  """A prism along y whose x-z section has a vertical side at x = -0.02 and a side tilted by tilt."""
  h = 0.02
  top = h - 2 * h * math.tan(math.radians(tilt_deg))
  section = np.array([[-h, -h], [h, -h], [top, h], [-h, h]])
  pts = [(x, y, z) for x, z in section for y in (-0.015, 0.015)]
  return trimesh.convex.convex_hull(np.array(pts))


def test_second_normal_is_checked():
  mesh = _right_trapezoid_prism(30.0)
  tilted = np.array([math.cos(math.radians(30.0)), 0.0, math.sin(math.radians(30.0))])

  def side_contacts(grasps):
    points = grasps.contact_points.reshape(-1, 3)
    vertical = np.abs(points[:, 0] + 0.02) < 1e-9
    on_tilted = np.abs(points @ tilted - np.array([0.02, 0, -0.02]) @ tilted) < 1e-9
    return vertical | on_tilted

  # μ = 0.7 (35°) admits the 30° vertical-tilted pairs; μ = 0.3 (16.7°) admits none: from the
  # tilted side the first normal is exactly along the ray and only the second one fails.
  loose = sample_antipodal(mesh, num_grasps=40, friction=0.7, rng=np.random.default_rng(3))
  assert side_contacts(loose).any()
  strict = sample_antipodal(mesh, num_grasps=40, friction=0.3, rng=np.random.default_rng(3))
  assert not side_contacts(strict).any()
  _assert_antipodal(mesh, strict, 0.3)


def test_avoid_below_z():
  mesh = _box()
  floor = -BOX_HALF[2]
  grasps = sample_antipodal(mesh, num_grasps=20, friction=FRICTION, rng=np.random.default_rng(4),
                            config=SamplerConfig(avoid_below_z=floor))
  centres, rot, half = _world_boxes(grasps, sweep=True)
  lowest = centres[:, 2] - np.einsum("bj,bj->b", np.abs(rot[:, 2, :]), half)
  assert np.all(lowest >= floor)
  # Without the option some grasps come from below the platform top.
  free = sample_antipodal(mesh, num_grasps=20, friction=FRICTION, rng=np.random.default_rng(4))
  centres, rot, half = _world_boxes(free, sweep=True)
  assert np.any(centres[:, 2] - np.einsum("bj,bj->b", np.abs(rot[:, 2, :]), half) < floor)


def test_exact_count_requested():
  grasps = sample_antipodal(_box(), num_grasps=7, rng=np.random.default_rng(5))
  assert len(grasps) == 7


def test_too_wide_object_raises():
  cube = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
  with pytest.raises(InputError, match="admits only 0 of the 5 requested") as info:
    sample_antipodal(cube, num_grasps=5, rng=np.random.default_rng(0))
  assert "\n" not in str(info.value)


@pytest.mark.parametrize("kwargs, match", [
    ({"num_grasps": 0}, "num_grasps"),
    ({"friction": -0.1}, "friction"),
    ({"friction": float("nan")}, "friction"),
])
def test_bad_arguments(kwargs, match):
  with pytest.raises(InputError, match=match):
    sample_antipodal(_box(), rng=np.random.default_rng(0), **kwargs)


def test_bad_config():
  with pytest.raises(InputError, match="friction_safety"):
    SamplerConfig(friction_safety=0.5)


def test_finger_sweep_is_checked():
  # A 2 cm cube with a separate block 3-3.5 cm out along +x: the fingers clear the block when
  # standing at the cube's width, but not on their way in from fully open (4 cm).
  cube = trimesh.creation.box(extents=(0.02, 0.02, 0.02))
  block = trimesh.creation.box(extents=(0.005, 0.04, 0.04))
  block.apply_translation((0.0325, 0.0, 0.0))
  poly = ConvexPolytope.from_points(block.vertices)

  def sweeps_through_block(grasps):
    centres, rot, half = _world_boxes(grasps, sweep=True)
    return boxes_intersect(poly, centres, rot, half).reshape(len(grasps), NUM_BOXES).any(axis=1)

  def standing_on_block(grasps):
    centres, rot, half = _world_boxes(grasps, sweep=False)
    return boxes_intersect(poly, centres, rot, half).reshape(len(grasps), NUM_BOXES).any(axis=1)

  parts = [cube, block]
  swept = sample_antipodal(cube, num_grasps=30, rng=np.random.default_rng(6), collision_parts=parts)
  assert not sweeps_through_block(swept).any()
  still = sample_antipodal(cube, num_grasps=30, rng=np.random.default_rng(6), collision_parts=parts,
                           config=SamplerConfig(check_sweep=False))
  assert not standing_on_block(still).any()
  assert sweeps_through_block(still).any()
