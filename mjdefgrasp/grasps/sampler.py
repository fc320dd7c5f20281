"""Antipodal grasp sampler for the parallel-jaw hand, seeded and collision-checked.

For surface points spread over the object, a ray along the inward normal finds where the jaw's
contact line leaves the object again; the pair is antipodal when both surface normals lie inside
the friction cone about that line (DefGraspSim's sampler checked only the first). Each pair gives
several approach directions about the line; the palm is placed so the contact midpoint sits at the
pad centre, and poses whose hand boxes (palm, pads, finger bodies, swept from fully open to the
contact width) overlap the object's convex parts are dropped. A farthest-point pick over contact
midpoint and approach direction spreads the returned grasps.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import trimesh

from mjdefgrasp.errors import InputError
from mjdefgrasp.grasps import rotation
from mjdefgrasp.grasps.collision import ConvexPolytope, boxes_intersect
from mjdefgrasp.grasps.hand_boxes import NUM_BOXES, hand_boxes
from mjdefgrasp.grasps.pose import GraspSet
from mjdefgrasp.hand.geometry import FRANKA, HandGeometry

# Rays × triangles handled at once by the ray caster (bounds temporary memory).
_RAY_CHUNK_ENTRIES = 1_000_000
# Ray hits closer than this fraction of the object's size are the start face or its neighbours.
_SELF_HIT_FRACTION = 1e-9
# Slack on the friction-cone cosine so exactly antipodal facets pass despite round-off.
_CONE_COS_SLACK = 1e-12


@dataclasses.dataclass(frozen=True, kw_only=True)
class SamplerConfig:
  """Options of sample_antipodal (lengths [m], angles [rad]).

  Attributes:
    friction_safety: the cone test uses μ / friction_safety, >= 1 (1 = the plain Coulomb cone).
    width_margin: a pair is kept if its width <= 2 · max_travel - width_margin [m].
    min_width: pairs narrower than this are dropped (edges, slivers) [m].
    clearance: every hand box is grown by this much, and the pads start this far outside the
      contacts, so the coacd parts' bulge and round-off don't count as contact [m].
    check_sweep: also require the fingers' path from fully open to the contact width to be free.
    avoid_below_z: if set, drop poses with any hand box below this mesh-frame height (the
      platform top) [m]; None because the simulation turns gripper-platform collisions off.
    approaches_per_pair: approach directions tried about each contact line, evenly spaced with a
      random phase.
    candidate_factor: surface points tried per round = candidate_factor · num_grasps (at least
      min_candidates).
    min_candidates: lower bound on surface points per round.
    oversample: area-weighted samples drawn per surface point kept by farthest-point thinning.
    pool_factor: stop sampling once this many times num_grasps valid poses are pooled.
    max_rounds: rounds of fresh surface points before giving up.
    approach_spread_weight: weight of the approach direction, in units of the object's bounding
      diagonal, against the contact midpoint in the final spreading pick.
  """

  friction_safety: float = 1.0
  width_margin: float = 0.005
  min_width: float = 0.002
  clearance: float = 0.002
  check_sweep: bool = True
  avoid_below_z: float | None = None
  approaches_per_pair: int = 8
  candidate_factor: float = 4.0
  min_candidates: int = 64
  oversample: int = 20
  pool_factor: float = 4.0
  max_rounds: int = 8
  approach_spread_weight: float = 0.25

  def __post_init__(self):
    if not self.friction_safety >= 1.0:
      raise InputError(f"friction_safety must be >= 1, got {self.friction_safety:g}")
    for name in ("width_margin", "min_width", "clearance"):
      if not getattr(self, name) >= 0.0:
        raise InputError(f"sampler {name} must be >= 0 m, got {getattr(self, name):g}")
    for name in ("approaches_per_pair", "min_candidates", "oversample", "max_rounds"):
      if int(getattr(self, name)) < 1:
        raise InputError(f"sampler {name} must be >= 1, got {getattr(self, name)}")
    if not (self.candidate_factor > 0 and self.pool_factor >= 1 and self.approach_spread_weight >= 0):
      raise InputError("sampler candidate_factor must be > 0, pool_factor >= 1, approach_spread_weight >= 0")


def friction_cone_cos(friction: float, safety: float = 1.0) -> float:
  """Cosine of the friction cone's half angle atan(μ / safety)."""
  return math.cos(math.atan(friction / safety))


def sample_antipodal(surface: trimesh.Trimesh, *, num_grasps: int = 50, friction: float = 0.7,
                     rng: np.random.Generator, geometry: HandGeometry = FRANKA,
                     collision_parts: list[trimesh.Trimesh] | None = None,
                     config: SamplerConfig = SamplerConfig()) -> GraspSet:
  """num_grasps antipodal, collision-free grasp poses on a watertight surface (mesh frame).

  Args:
    surface: the object's watertight surface mesh [m].
    num_grasps: grasps to return, >= 1.
    friction: Coulomb friction coefficient μ of the contacts, >= 0.
    rng: the only source of randomness; the same seed gives the same grasps.
    geometry: hand dimensions.
    collision_parts: convex pieces the hand must not overlap (the coacd rigid twin); None uses
      the convex hull of `surface`, which is exact for convex objects and rejects grasps that
      reach into concavities.
    config: sampler options.

  Returns:
    A GraspSet of exactly num_grasps poses with contact_points and jaw_width.

  Raises:
    InputError: bad arguments, or the object admits fewer valid grasps than requested.
  """
  if int(num_grasps) != num_grasps or num_grasps < 1:
    raise InputError(f"num_grasps must be a positive integer, got {num_grasps}")
  num_grasps = int(num_grasps)
  if not (math.isfinite(friction) and friction >= 0):
    raise InputError(f"friction must be a finite number >= 0, got {friction}")
  if len(surface.faces) == 0:
    raise InputError("the surface mesh has no faces to grasp")
  max_width = 2.0 * geometry.max_travel - config.width_margin
  if max_width <= config.min_width:
    raise InputError(f"width_margin {config.width_margin:g} m leaves no usable jaw opening")

  parts = collision_parts if collision_parts is not None else [surface.convex_hull]
  polytopes = [ConvexPolytope.from_points(np.asarray(p.vertices)) for p in parts]
  vertices = np.asarray(surface.vertices, dtype=np.float64)
  faces = np.asarray(surface.faces)
  triangles = vertices[faces]
  normals = np.asarray(surface.face_normals, dtype=np.float64)
  areas = np.asarray(surface.area_faces, dtype=np.float64)
  diagonal = float(np.linalg.norm(np.ptp(vertices, axis=0)))
  cone_cos = friction_cone_cos(friction, config.friction_safety) - _CONE_COS_SLACK

  per_round = max(config.min_candidates, math.ceil(config.candidate_factor * num_grasps))
  pool: list[_Candidates] = []
  pooled = 0
  stats = _Stats()
  for _ in range(config.max_rounds):
    points, face_ids = _sample_surface(triangles, areas, per_round * config.oversample, rng)
    keep = farthest_point_indices(points, per_round, rng)
    points, face_ids = points[keep], face_ids[keep]
    pairs = _antipodal_pairs(triangles, normals, points, face_ids, cone_cos=cone_cos,
                             min_width=config.min_width, max_width=max_width,
                             self_hit=_SELF_HIT_FRACTION * diagonal, stats=stats)
    cands = _poses_for_pairs(pairs, geometry, config, rng)
    stats.poses += len(cands.width)
    cands = _collision_free(cands, polytopes, geometry, config)
    stats.free += len(cands.width)
    pool.append(cands)
    pooled += len(cands.width)
    if pooled >= config.pool_factor * num_grasps:
      break
  if pooled < num_grasps:
    raise InputError(
        f"the object admits only {pooled} of the {num_grasps} requested grasps: of {stats.points} "
        f"surface points, {stats.within_reach} had an opposite surface within the {max_width:.3f} m "
        f"jaw opening, {stats.antipodal} passed both friction-cone checks (mu={friction:g}), and "
        f"{stats.free} of {stats.poses} hand poses were collision-free")
  cands = _Candidates.concatenate(pool)
  features = np.concatenate(
      [cands.midpoint, config.approach_spread_weight * diagonal * cands.rot[:, :, 2]], axis=1)
  pick = farthest_point_indices(features, num_grasps, rng)
  poses = np.concatenate([cands.position[pick], rotation.matrix_to_quat(cands.rot[pick])], axis=1)
  return GraspSet(poses=poses, contact_points=cands.contacts[pick], jaw_width=cands.width[pick])


@dataclasses.dataclass
class _Stats:
  points: int = 0
  within_reach: int = 0
  antipodal: int = 0
  poses: int = 0
  free: int = 0


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Candidates:
  """Candidate poses: contacts (M, 2, 3), width (M,), midpoint (M, 3), rot (M, 3, 3), position (M, 3)."""

  contacts: np.ndarray
  width: np.ndarray
  midpoint: np.ndarray
  rot: np.ndarray
  position: np.ndarray

  def take(self, index: np.ndarray) -> _Candidates:
    return _Candidates(**{f.name: getattr(self, f.name)[index] for f in dataclasses.fields(self)})

  @staticmethod
  def concatenate(parts: list[_Candidates]) -> _Candidates:
    return _Candidates(**{f.name: np.concatenate([getattr(p, f.name) for p in parts])
                          for f in dataclasses.fields(_Candidates)})


def _sample_surface(triangles: np.ndarray, areas: np.ndarray, count: int,
                    rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
  """Area-weighted uniform points on the surface (count, 3) and their face ids (count,)."""
  face_ids = rng.choice(len(areas), size=count, p=areas / areas.sum())
  u, v = rng.random(count), rng.random(count)
  flip = u + v > 1.0  # fold the unit square onto the triangle
  u, v = np.where(flip, 1.0 - u, u), np.where(flip, 1.0 - v, v)
  tri = triangles[face_ids]
  points = tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0])
  return points, face_ids


def farthest_point_indices(points: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
  """Indices of min(count, len(points)) points picked greedily farthest from those already picked.

  The first pick is random (rng), so the result is deterministic for a seed.
  """
  points = np.asarray(points, dtype=np.float64)
  count = min(count, len(points))
  picked = np.empty(count, dtype=np.int64)
  picked[0] = rng.integers(len(points))
  dist = np.linalg.norm(points - points[picked[0]], axis=1)
  for i in range(1, count):
    picked[i] = int(np.argmax(dist))
    dist = np.minimum(dist, np.linalg.norm(points - points[picked[i]], axis=1))
  return picked


def cast_rays(triangles: np.ndarray, origins: np.ndarray, directions: np.ndarray, *,
              skip_faces: np.ndarray | None = None, min_t: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
  """First triangle hit by each ray (Möller–Trumbore), ignoring hits at t <= min_t.

  Args:
    triangles: (F, 3, 3) vertex positions.
    origins, directions: (R, 3) rays; directions unit.
    skip_faces: (R,) a face each ray ignores (the one it starts on), or None.
    min_t: smallest accepted distance along the ray.

  Returns:
    t (R,) distance to the hit (inf if none) and face (R,) hit face id (-1 if none).
  """
  v0 = triangles[:, 0]
  e1 = triangles[:, 1] - v0
  e2 = triangles[:, 2] - v0
  n_rays = len(origins)
  best_t = np.full(n_rays, np.inf)
  best_f = np.full(n_rays, -1, dtype=np.int64)
  chunk = max(1, _RAY_CHUNK_ENTRIES // max(len(triangles), 1))
  face_index = np.arange(len(triangles))
  for start in range(0, n_rays, chunk):
    o = origins[start:start + chunk, None]
    d = directions[start:start + chunk, None]
    p = np.cross(d, e2[None])
    det = np.einsum("rfk,fk->rf", p, e1)
    with np.errstate(divide="ignore", invalid="ignore"):
      inv = 1.0 / det
      s = o - v0[None]
      u = np.einsum("rfk,rfk->rf", s, p) * inv
      q = np.cross(s, e1[None])
      v = np.einsum("rfk,rfk->rf", d, q) * inv
      t = np.einsum("rfk,fk->rf", q, e2) * inv
      # Parallel rays (det == 0) give NaN, and NaN compares False: they never hit.
      hit = (u >= 0) & (v >= 0) & (u + v <= 1) & (t > min_t)
    if skip_faces is not None:
      hit &= face_index[None] != skip_faces[start:start + chunk, None]
    t = np.where(hit, t, np.inf)
    arg = np.argmin(t, axis=1)
    rows = np.arange(len(arg))
    best_t[start:start + chunk] = t[rows, arg]
    best_f[start:start + chunk] = np.where(np.isfinite(t[rows, arg]), arg, -1)
  return best_t, best_f


def _antipodal_pairs(triangles: np.ndarray, normals: np.ndarray, points: np.ndarray,
                     face_ids: np.ndarray, *, cone_cos: float, min_width: float, max_width: float,
                     self_hit: float, stats: _Stats) -> tuple[np.ndarray, np.ndarray]:
  """Contact pairs (P, 2, 3) and widths (P,) from the points' inward-normal rays."""
  stats.points += len(points)
  inward = -normals[face_ids]
  t, hit_face = cast_rays(triangles, points, inward, skip_faces=face_ids, min_t=self_hit)
  ok = np.isfinite(t) & (t >= min_width) & (t <= max_width)
  stats.within_reach += int(ok.sum())
  p, t, hit_face, n_p = points[ok], t[ok], hit_face[ok], normals[face_ids[ok]]
  q = p - n_p * t[:, None]
  line = (q - p) / t[:, None]
  n_q = normals[hit_face]
  # The contact line must push into the object at both ends: the first pad presses along +line
  # against outward normal n_p, the second along -line against n_q. A ray that enters rather than
  # leaves the surface (n_q · line <= 0) means the mesh is open here, and fails too.
  cos_p = -np.einsum("ij,ij->i", line, n_p)
  cos_q = np.einsum("ij,ij->i", line, n_q)
  good = (cos_p >= cone_cos) & (cos_q >= cone_cos)
  stats.antipodal += int(good.sum())
  return np.stack([p[good], q[good]], axis=1), t[good]


def _poses_for_pairs(pairs: tuple[np.ndarray, np.ndarray], geometry: HandGeometry,
                     config: SamplerConfig, rng: np.random.Generator) -> _Candidates:
  contacts, width = pairs
  n_app = config.approaches_per_pair
  x_axis = (contacts[:, 1] - contacts[:, 0]) / width[:, None]
  u, v = rotation.orthonormal_basis(x_axis)
  phase = rng.random(len(width))[:, None] * 2.0 * math.pi
  angle = phase + 2.0 * math.pi * np.arange(n_app)[None] / n_app  # (P, n_app)
  z_axis = np.cos(angle)[..., None] * u[:, None] + np.sin(angle)[..., None] * v[:, None]
  x_axis = np.broadcast_to(x_axis[:, None], z_axis.shape)
  rot = rotation.frame_from_axes(x_axis, z_axis).reshape(-1, 3, 3)
  midpoint = np.repeat(0.5 * (contacts[:, 0] + contacts[:, 1]), n_app, axis=0)
  # Pad centre on the hand's z axis (y = 0) at pad_centre_z.
  position = midpoint - geometry.pad_centre_z * rot[:, :, 2]
  return _Candidates(contacts=np.repeat(contacts, n_app, axis=0), width=np.repeat(width, n_app),
                     midpoint=midpoint, rot=rot, position=position)


def hand_boxes_in_mesh_frame(rot: np.ndarray, position: np.ndarray, width: np.ndarray,
                             geometry: HandGeometry, config: SamplerConfig) -> tuple[np.ndarray, ...]:
  """Hand boxes of poses (rot (M, 3, 3), position (M, 3)) with jaw width (M,) [m].

  Returns centres (M, K, 3), axes (M, K, 3, 3) (columns = box axes) and half sizes (M, K, 3),
  K = NUM_BOXES, in the mesh frame.
  """
  centres, half = hand_boxes(geometry, 0.5 * width, clearance=config.clearance,
                             sweep=config.check_sweep)
  centres = np.einsum("mij,mkj->mki", rot, centres) + position[:, None]
  axes = np.broadcast_to(rot[:, None], (len(rot), NUM_BOXES, 3, 3))
  return centres, axes, half


def _collision_free(cands: _Candidates, polytopes: list[ConvexPolytope], geometry: HandGeometry,
                    config: SamplerConfig) -> _Candidates:
  if len(cands.width) == 0:
    return cands
  centres, axes, half = hand_boxes_in_mesh_frame(cands.rot, cands.position, cands.width, geometry,
                                                 config)
  m = len(cands.width)
  free = np.ones(m, dtype=bool)
  if config.avoid_below_z is not None:
    lowest = centres[..., 2] - np.einsum("mkj,mkj->mk", np.abs(axes[:, :, 2, :]), half)
    free &= np.all(lowest >= config.avoid_below_z, axis=1)
  flat_c, flat_a, flat_h = centres.reshape(-1, 3), axes.reshape(-1, 3, 3), half.reshape(-1, 3)
  for poly in polytopes:
    live = np.repeat(free, NUM_BOXES)
    hits = np.zeros(m * NUM_BOXES, dtype=bool)
    hits[live] = boxes_intersect(poly, flat_c[live], flat_a[live], flat_h[live])
    free &= ~hits.reshape(m, NUM_BOXES).any(axis=1)
  return cands.take(np.nonzero(free)[0])
