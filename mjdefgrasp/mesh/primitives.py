"""The nine procedural primitives, sized for the Franka's 8 cm jaw (dimensions in metres).

The paper analyses six of its nine primitives (rectangular prism, spheroid, cup, ring, hollow
flask, cylinder); ``sphere_flat``, ``cone`` and ``torus`` are our three. Every primitive is a
closed surface centred on its bounding box, z up, resting orientation as it lies on the platform.
Each can be grasped across at least one direction narrower than 8 cm.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import trimesh

from mjdefgrasp.errors import InputError

# Facets per full turn of a surface of revolution: fine enough that the facet error (r·(1−cos π/n))
# stays below 0.1 mm for the largest radius here, well under any element size.
_SECTIONS = 40


@dataclasses.dataclass(frozen=True)
class Primitive:
  """name: the name accepted wherever a mesh path is; size: human-readable dimensions."""

  name: str
  size: str
  make: Callable[[], trimesh.Trimesh]


def _revolve(profile) -> trimesh.Trimesh:
  mesh = trimesh.creation.revolve(np.asarray(profile, dtype=np.float64), sections=_SECTIONS)
  return mesh


def _arc(centre, radius, start, stop, n):
  angles = np.linspace(start, stop, n)
  return np.c_[centre[0] + radius * np.cos(angles), centre[1] + radius * np.sin(angles)]


def prism() -> trimesh.Trimesh:
  return trimesh.creation.box(extents=(0.10, 0.03, 0.04))


def spheroid() -> trimesh.Trimesh:
  # Prolate: an ellipse revolved about its major axis (x).
  mesh = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
  mesh.apply_scale((0.04, 0.025, 0.025))
  return mesh


_CUP_RADIUS, _CUP_HEIGHT, _CUP_WALL, _CUP_BASE = 0.035, 0.08, 0.005, 0.006


def cup() -> trimesh.Trimesh:
  r, h, w, b = _CUP_RADIUS, _CUP_HEIGHT, _CUP_WALL, _CUP_BASE
  return _revolve([[0, 0], [r, 0], [r, h], [r - w, h], [r - w, b], [0, b]])


def ring() -> trimesh.Trimesh:
  r, h, w = _CUP_RADIUS, _CUP_HEIGHT, _CUP_WALL
  return _revolve([[r - w, 0], [r, 0], [r, h], [r - w, h], [r - w, 0]])


def _elliptic_prism(a: float, b: float, height: float, sections: int) -> trimesh.Trimesh:
  angles = np.linspace(0.0, 2.0 * np.pi, sections, endpoint=False)
  ring_xy = np.c_[a * np.cos(angles), b * np.sin(angles)]
  bottom = np.c_[ring_xy, np.zeros(sections)]
  top = np.c_[ring_xy, np.full(sections, height)]
  vertices = np.vstack([bottom, top, [[0, 0, 0], [0, 0, height]]])
  i = np.arange(sections)
  j = (i + 1) % sections
  c_bottom, c_top = 2 * sections, 2 * sections + 1
  faces = np.vstack([
    np.c_[i, j, sections + j],
    np.c_[i, sections + j, sections + i],
    np.c_[np.full(sections, c_bottom), j, i],
    np.c_[np.full(sections, c_top), sections + i, sections + j],
  ])
  mesh = trimesh.Trimesh(vertices, faces, process=True)
  if mesh.volume < 0:
    mesh.invert()
  return mesh


def flask() -> trimesh.Trimesh:
  # Closed hollow bottle of elliptical cross-section: outer shell minus an inward-facing cavity.
  a, b, h, wall = 0.035, 0.02, 0.09, 0.004
  outer = _elliptic_prism(a, b, h, _SECTIONS)
  inner = _elliptic_prism(a - wall, b - wall, h - 2 * wall, _SECTIONS)
  inner.apply_translation((0, 0, wall))
  inner.invert()
  return trimesh.util.concatenate([outer, inner])


def cylinder() -> trimesh.Trimesh:
  mesh = trimesh.creation.cylinder(radius=0.02, height=0.10, sections=_SECTIONS)
  mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (0, 1, 0)))  # lying along x
  # That leaves an edge between two facets lowest, off which the cylinder rolls while it settles;
  # half a facet about its axis puts a facet down (tools/settle_motion.py).
  mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / _SECTIONS, (1, 0, 0)))
  return mesh


def sphere_flat() -> trimesh.Trimesh:
  # A sphere cut by a horizontal plane so it stands on a flat base (fruit, ball on a seat).
  radius, cut = 0.03, -0.02
  start = np.arcsin(cut / radius)
  arc = _arc((0.0, 0.0), radius, start, np.pi / 2, 17)
  arc[-1, 0] = 0.0
  return _revolve(np.vstack([[0.0, cut], arc]))


def cone() -> trimesh.Trimesh:
  # Truncated just below the apex so no element degenerates there.
  return _revolve([[0, 0], [0.03, 0], [0.004, 0.07], [0, 0.07]])


def torus() -> trimesh.Trimesh:
  major, minor = 0.03, 0.012
  return _revolve(_arc((major, 0.0), minor, -np.pi, np.pi, 17))


PRIMITIVES: dict[str, Primitive] = {
  p.name: p
  for p in (
    Primitive("prism", "rectangular prism 0.10 × 0.03 × 0.04 m (x × y × z)", prism),
    Primitive("spheroid", "prolate spheroid, semi-axes 0.04 × 0.025 × 0.025 m", spheroid),
    Primitive("cup", "cup, outer radius 0.035 m, height 0.08 m, wall 5 mm, base 6 mm", cup),
    Primitive("ring", "ring (cup without base), outer radius 0.035 m, height 0.08 m, wall 5 mm", ring),
    Primitive("flask", "hollow flask, elliptical section 0.07 × 0.04 m, height 0.09 m, wall 4 mm", flask),
    Primitive("cylinder", "cylinder lying along x, radius 0.02 m, length 0.10 m", cylinder),
    Primitive("sphere_flat", "sphere of radius 0.03 m with a flat base 2 cm below its centre", sphere_flat),
    Primitive("cone", "cone, base radius 0.03 m, height 0.07 m, tip truncated at 4 mm radius", cone),
    Primitive("torus", "torus lying flat, major radius 0.03 m, tube radius 0.012 m", torus),
  )
}

DEFAULT_OBJECT = "prism"


def is_primitive(name: str) -> bool:
  return name in PRIMITIVES


def make_primitive(name: str) -> trimesh.Trimesh:
  """The primitive's closed surface, centred on its bounding box."""
  try:
    primitive = PRIMITIVES[name]
  except KeyError:
    raise InputError(f"unknown primitive {name!r}; choose one of {', '.join(PRIMITIVES)}") from None
  mesh = primitive.make()
  trimesh.repair.fix_winding(mesh)
  if mesh.volume < 0:
    mesh.invert()
  mesh.apply_translation(-mesh.bounds.mean(axis=0))
  return mesh
