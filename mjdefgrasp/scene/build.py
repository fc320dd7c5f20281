"""Object + material → MJCF scene (from xml_templates/), with the object resting on a platform."""

from __future__ import annotations

import dataclasses
import math
import pathlib
import string

import mujoco
import numpy as np

from mjdefgrasp import _paths, elasticity
from mjdefgrasp.errors import InputError
from mjdefgrasp.material import ElasticModel, Material
from mjdefgrasp.mesh import io
from mjdefgrasp.mesh.source import ObjectGeometry
from mjdefgrasp.scene import rigid

FLEX_NAME = "object"


@dataclasses.dataclass(frozen=True, kw_only=True)
class SceneConfig:
  """Simulation and contact settings of a grasp scene (MUJOCO-FACTS.md explains the choices).

  Attributes:
    timestep: simulation step [s].
    solver: constraint solver; "auto" = CG below newton_min_young, Newton from it on.
    newton_min_young: Young's modulus [Pa] from which "auto" picks Newton. tools/bench_contact.py
      on the held prism: at 2e5 Pa CG 134 steps/s, Newton 48, the same sinking (0.08 mm/s); at
      2e9 Pa CG is under-converged (0.27 mm/s sinking, 55 steps/s), Newton 0.05 mm/s at 74 steps/s.
    impratio: frictional-to-normal constraint impedance ratio [-].
    tolerance: constraint solver tolerance [-].
    iterations: solver iteration cap (also caps the discrete integrator's M+K solve).
    contact_solref: contact (timeconst [s], dampratio [-]).
    contact_solimp: contact impedance (dmin, dmax, width [m], midpoint, power).
    flex_radius: collision radius around the flex surface [m].
    drop_gap: initial gap between the object's lowest node and the platform top [m].
    platform_half_size: platform box half extents [m], shape (3,).
    platform_mass: [kg] (weight compensated; its inertia sets how the lift servo responds).
    platform_travel: how far the platform can be lowered [m].
    platform_kp: lift servo stiffness [N/m] (integrated implicitly by the discrete integrator).
    platform_damping_ratio: lift servo damping ratio [-].
    gmsh_min_nodes: meshes with at least this many nodes go to a side .msh file (type="gmsh")
      instead of inline points, keeping the XML readable.
    memory: MuJoCo arena size (MJCF <size memory>).
  """

  timestep: float = 1e-3
  solver: str = "auto"
  newton_min_young: float = 1e8
  impratio: float = 100.0
  tolerance: float = 1e-6
  iterations: int = 1000
  # Stiff, nearly hard contacts (timeconst 2 dt, dmax 0.9999) and impratio 100: with the paper's
  # 1.3 force margin softer contacts (solref 0.005, dmax 0.99, impratio 10) let a held prism sink
  # ~1.2 mm/s; these give 0.05-0.08 mm/s (tools/bench_contact.py).
  contact_solref: tuple[float, float] = (0.002, 1.0)
  contact_solimp: tuple[float, float, float, float, float] = (0.95, 0.9999, 0.001, 0.5, 2.0)
  flex_radius: float = 0.0005
  drop_gap: float = 0.0005
  platform_half_size: tuple[float, float, float] = (0.12, 0.12, 0.01)
  platform_mass: float = 1.0
  platform_travel: float = 0.15
  platform_kp: float = 2e4
  platform_damping_ratio: float = 1.0
  gmsh_min_nodes: int = 3000
  memory: str = "256M"

  def with_timestep(self, timestep: float | None) -> SceneConfig:
    """The same scene stepped at `timestep` [s], its contacts as stiff as at this scene's step
    (None: this scene's step, unchanged).

    Under the discrete integrator MuJoCo honours a contact's spring while timeconst · dampratio ≥
    the step (its refsafe replaces stiffer rows, in C and in MuJoCo Warp alike), so the contacts
    keep their solref up to that step. Past it the time constant is raised to the step, and each
    impedance bound's 1 − d is lowered by (timeconst_old / timeconst_new)², down to MuJoCo's cap
    d ≤ 0.9999: the rest penetration under a load, a_u (1 − d) timeconst² dampratio² (MuJoCo's
    modeling guide), stays what it was (tests/test_object_pipeline.py).
    """
    if timestep is None:
      return self
    if not 0 < timestep < math.inf:
      raise InputError(f"the timestep must be a finite step > 0 s, got {timestep:g}")
    timeconst, dampratio = self.contact_solref
    resolved = timestep / dampratio
    if timeconst >= resolved:
      return dataclasses.replace(self, timestep=float(timestep))
    shrink = (timeconst / resolved) ** 2
    dmin, dmax, *shape = self.contact_solimp
    return dataclasses.replace(
      self,
      timestep=float(timestep),
      contact_solref=(resolved, dampratio),
      contact_solimp=(*(min(1.0 - (1.0 - d) * shrink, mujoco.mjMAXIMP) for d in (dmin, dmax)), *shape),
    )


@dataclasses.dataclass(frozen=True, kw_only=True)
class Scene:
  """A complete MJCF scene.

  Attributes:
    xml: the scene's MJCF text.
    assets: side files the XML references by name (gmsh file, rigid-twin STL parts) as bytes.
    object: the object it holds.
    material: the object's material.
    offset: mesh frame → world translation of the object [m], shape (3,).
    mass: object mass ρ·V [kg].
  """

  xml: str
  assets: dict[str, bytes]
  object: ObjectGeometry
  material: Material
  offset: np.ndarray
  mass: float

  def write(self, path: str | pathlib.Path) -> pathlib.Path:
    """Writes the XML and its side files (named relative to the XML's folder)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    for name, data in self.assets.items():
      target = path.parent / name
      target.parent.mkdir(parents=True, exist_ok=True)
      target.write_bytes(data)
    path.write_text(self.xml)
    return path


def _fmt(values) -> str:
  return " ".join(f"{float(v):.9g}" for v in np.ravel(values))


def object_offset(obj: ObjectGeometry, config: SceneConfig) -> np.ndarray:
  """Puts the object's bounding-box centre over the origin and its lowest node drop_gap above the platform."""
  lo, hi = obj.tet.nodes.min(axis=0), obj.tet.nodes.max(axis=0)
  centre = 0.5 * (lo + hi)
  return np.array([-centre[0], -centre[1], config.drop_gap - lo[2]])


def build_scene(
  obj: ObjectGeometry, material: Material, *, config: SceneConfig = SceneConfig(), asset_prefix: str = "object"
) -> Scene:
  """The grasp scene of one object and material. Side files are named ``{asset_prefix}_*``."""
  offset = object_offset(obj, config)
  mass = material.density * obj.tet.volume
  assets: dict[str, bytes] = {}
  templates = _paths.templates_dir()

  if material.model is ElasticModel.RIGID:
    object_xml, asset_xml = _rigid_object(obj, material, offset, mass, config, assets, asset_prefix)
  else:
    object_xml = _flex_object(obj, material, offset, mass, config, assets, asset_prefix, templates)
    asset_xml = ""

  platform_kv = 2.0 * config.platform_damping_ratio * np.sqrt(config.platform_kp * config.platform_mass)
  extension = elasticity.extension_xml(material, flex_name=FLEX_NAME) if material.model is not ElasticModel.RIGID else ""
  xml = string.Template((templates / "scene.xml").read_text()).substitute(
    model_name=f"mjdefgrasp_{obj.name}",
    object_name=obj.name,
    object_description=obj.description,
    material_summary=_material_summary(material),
    material_model=material.model.value,
    material_params=_fmt([material.young, material.poisson, material.density, material.friction, material.damping]),
    timestep=f"{config.timestep:g}",
    solver=_solver(config, material),
    impratio=f"{config.impratio:g}",
    tolerance=f"{config.tolerance:g}",
    iterations=config.iterations,
    memory=config.memory,
    object_offset=_fmt(offset),
    extension=f"  <extension>\n    {extension}\n  </extension>\n" if extension else "",
    platform_friction=f"{material.friction:g} 0.005 0.0001",
    contact_solref=_fmt(config.contact_solref),
    assets=asset_xml,
    floor_z=f"{-2 * config.platform_half_size[2] - config.platform_travel - 0.01:g}",
    platform_range=_fmt([-config.platform_travel, 0.0]),
    platform_half_size=_fmt(config.platform_half_size),
    platform_centre_z=f"{-config.platform_half_size[2]:g}",
    platform_mass=f"{config.platform_mass:g}",
    platform_kp=f"{config.platform_kp:g}",
    platform_kv=f"{platform_kv:.6g}",
    object=object_xml,
  )
  return Scene(xml=xml, assets=assets, object=obj, material=material, offset=offset, mass=mass)


def is_stiff(material: Material, config: SceneConfig) -> bool:
  """The stiff regime: a rigid object or E >= config.newton_min_young [Pa], where the scene's
  "auto" solver is Newton and `evaluate(backend="auto")` keeps the unit on MuJoCo C."""
  return material.model is ElasticModel.RIGID or material.young >= config.newton_min_young


def _solver(config: SceneConfig, material: Material) -> str:
  if config.solver != "auto":
    return config.solver
  return "Newton" if is_stiff(material, config) else "CG"


def _material_summary(material: Material) -> str:
  return (
    f"{material.model.value}, E = {material.young:g} Pa, nu = {material.poisson:g}, "
    f"rho = {material.density:g} kg/m^3, mu = {material.friction:g}, damping = {material.damping:g} s"
  )


def _flex_object(obj, material, offset, mass, config, assets, prefix, templates) -> str:
  if obj.tet.num_nodes >= config.gmsh_min_nodes:
    file_name = f"{prefix}_tet.msh"
    assets[file_name] = io.gmsh22_text(obj.tet).encode()
    flex_type, flex_data = "gmsh", f'file="{file_name}"'
  else:
    points = _fmt(obj.tet.nodes)
    elements = " ".join(str(int(i)) for i in obj.tet.tets.ravel())
    flex_type, flex_data = "direct", f'point="{points}"\n              element="{elements}"'
  children = elasticity.flexcomp_children_xml(material, flex_name=FLEX_NAME)
  return string.Template((templates / "object_flex.xml").read_text()).substitute(
    nodes=obj.tet.num_nodes,
    elements=obj.tet.num_elements,
    mass=f"{mass:.9g}",
    flex_type=flex_type,
    object_offset=_fmt(offset),
    flex_data=flex_data,
    flex_radius=f"{config.flex_radius:g}",
    rgba="0.85 0.45 0.35 1",
    friction=f"{material.friction:g} 0.005 0.0001",
    contact_solref=_fmt(config.contact_solref),
    contact_solimp=_fmt(config.contact_solimp),
    young=f"{material.young:.9g}",
    poisson=f"{material.poisson:.9g}",
    damping=f"{material.damping:.9g}",
    flex_children=f"      {children}" if children else "",
  )


def _rigid_object(obj, material, offset, mass, config, assets, prefix) -> tuple[str, str]:
  parts = rigid.convex_parts(obj.surface)
  surface = obj.surface.copy()
  surface.density = material.density
  com = surface.center_mass
  inertia = surface.moment_inertia * (mass / surface.mass)
  asset_lines, geom_lines = [], []
  for i, part in enumerate(parts):
    name = f"{prefix}_part{i}"
    file_name = f"{prefix}_parts/{name}.stl"
    assets[file_name] = part.export(file_type="stl")
    asset_lines.append(f'    <mesh name="{name}" file="{file_name}"/>')
    geom_lines.append(
      f'      <geom name="{name}" type="mesh" mesh="{name}" mass="0" rgba="0.85 0.45 0.35 1" '
      f'friction="{material.friction:g} 0.005 0.0001" solref="{_fmt(config.contact_solref)}" '
      f'solimp="{_fmt(config.contact_solimp)}"/>'
    )
  full = inertia[[0, 1, 2, 0, 0, 1], [0, 1, 2, 1, 2, 2]]
  xml = string.Template((_paths.templates_dir() / "object_rigid.xml").read_text()).substitute(
    parts=len(parts),
    mass=f"{mass:.9g}",
    object_offset=_fmt(offset),
    com=_fmt(com),
    inertia=_fmt(full),
    geoms="\n".join(geom_lines),
  )
  return xml, "\n".join(asset_lines)
