"""Loading scenes written by ``build_scene`` back into MuJoCo, material settings included."""

from __future__ import annotations

import dataclasses
import pathlib

import mujoco
import numpy as np

from mjdefgrasp import elasticity
from mjdefgrasp.errors import InputError
from mjdefgrasp.material import ElasticModel, Material
from mjdefgrasp.scene.build import FLEX_NAME, Scene
from mjdefgrasp.tetra.tetmesh import TetMesh


@dataclasses.dataclass(frozen=True, kw_only=True)
class SceneInfo:
  """What a scene file records about its object (from its <custom> section).

  object_name: name; material: the object's material; offset: mesh frame → world [m], shape (3,).
  """

  object_name: str
  material: Material
  offset: np.ndarray


def load_spec(source: str | pathlib.Path | Scene) -> mujoco.MjSpec:
  """An MjSpec of the scene with the settings MJCF cannot carry applied: the flex's lumped node
  masses (`lump_node_masses`) and Neo-Hookean's material switch."""
  if isinstance(source, Scene):
    spec = mujoco.MjSpec.from_string(source.xml, assets=source.assets)
  else:
    path = pathlib.Path(source)
    if not path.is_file():
      raise InputError(f"{path}: no such scene file")
    try:
      spec = mujoco.MjSpec.from_file(str(path))
    except ValueError as exc:
      raise InputError(f"{path}: not a loadable MJCF scene ({str(exc).splitlines()[0]})") from exc
  info = scene_info(spec)
  if info.material.model is not ElasticModel.RIGID:
    lump_node_masses(spec, flex_name=FLEX_NAME)
    elasticity.apply_to_spec(spec, info.material, flex_name=FLEX_NAME)
  return spec


# Part of every run's and study's config hash: results simulated with flexcomp's equal vertex
# masses (before lump_node_masses) are never resumed into a run that lumps them.
NODE_MASS_MODEL = "lumped by tetrahedron volume"


def lump_node_masses(spec: mujoco.MjSpec, *, flex_name: str) -> None:
  """Gives each vertex body of a 3D flex a quarter of the mass of every incident tetrahedron.

  flexcomp's `mass` gives every vertex the same share, which puts the centre of mass at the mean
  of the nodes: wherever the mesher placed nodes densely (up to 17 mm off the volume centroid on
  the cone primitive), and round objects roll until that point is lowest. Lumping keeps the total
  and puts the centre of mass at the volume centroid of the tetrahedra. Each body's rotational
  inertia (flexcomp's, from the vertex radius) is scaled with its mass. The compiled model's
  `body_mass[flex_vertbodyid]` holds the result (`GraspModel.node_mass`).
  """
  flex = elasticity.find_flex(spec, flex_name)
  if flex.dim != 3:
    raise InputError(f"flex {flex_name!r} is {flex.dim}D, not a tetrahedral mesh")
  bodies = [spec.body(flex.vertbody[i]) for i in range(len(flex.vertbody))]
  if any(body is None or body.parent.name != bodies[0].parent.name for body in bodies):
    # Positions are read in the parent's frame; one frame for all is what flexcomp builds.
    raise InputError(f"flex {flex_name!r}: its vertex bodies do not share one parent body")
  mesh = TetMesh(np.array([body.pos for body in bodies]), np.asarray(flex.elem, dtype=np.int64).reshape(-1, 4))
  equal = np.array([body.mass for body in bodies])
  share = mesh.lumped_node_volumes()
  masses = equal.sum() * share / share.sum()
  for body, mass, old in zip(bodies, masses, equal):
    body.inertia = body.inertia * (mass / old)
    body.mass = mass


def load_model(source: str | pathlib.Path | Scene) -> mujoco.MjModel:
  return load_spec(source).compile()


def scene_info(spec: mujoco.MjSpec) -> SceneInfo:
  texts = {t.name: t.data for t in spec.texts}
  numerics = {n.name: np.asarray(n.data, dtype=np.float64) for n in spec.numerics}
  try:
    young, poisson, density, friction, damping = numerics["mjdefgrasp_material_params"]
    material = Material(
      model=texts["mjdefgrasp_material"],
      young=young,
      poisson=poisson,
      density=density,
      friction=friction,
      damping=damping,
    )
    return SceneInfo(object_name=texts["mjdefgrasp_object"], material=material, offset=numerics["mjdefgrasp_object_offset"])
  except KeyError as missing:
    raise InputError(f"scene was not written by mjdefgrasp build (no {missing} entry in <custom>)") from None
