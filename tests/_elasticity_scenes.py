"""Small MJCF scenes shared by the elasticity tests (flexcomp grids; no external meshes)."""

from __future__ import annotations

import mujoco
import numpy as np

from mjdefgrasp import elasticity
from mjdefgrasp.material import ElasticModel, Material
from mjdefgrasp.tetra.tetmesh import TetMesh

OPTION = (
    '<option integrator="discrete" solver="CG" cone="elliptic" impratio="10" tolerance="1e-6"'
    ' iterations="1000" timestep="{timestep}"{extra}/>'
)


def grid_xml(
    material: Material,
    *,
    count: int = 3,
    spacing: float = 0.01,
    pos=(0.0, 0.0, 0.1),
    timestep: float = 0.001,
    gravity: bool = True,
    bodies: str = "",
    actuators: str = "",
    contact: str = '<contact condim="3" friction="0.7" solref="0.005 1" selfcollide="none"/>',
) -> str:
  """A count³-vertex cube flexcomp named "object" with the material's elastic model."""
  extra = "" if gravity else ' gravity="0 0 0"'
  return f"""
<mujoco>
  <extension>{elasticity.extension_xml(material, flex_name="object")}</extension>
  {OPTION.format(timestep=timestep, extra=extra)}
  <worldbody>
    {bodies}
    <flexcomp name="object" type="grid" count="{count} {count} {count}"
              spacing="{spacing} {spacing} {spacing}" pos="{pos[0]} {pos[1]} {pos[2]}" dim="3"
              mass="{material.density * ((count - 1) * spacing) ** 3}" radius="0.0005">
      {contact}
      <elasticity young="{material.young!r}" poisson="{material.poisson!r}" damping="{material.damping!r}"/>
      {elasticity.flexcomp_children_xml(material, flex_name="object")}
    </flexcomp>
  </worldbody>
  <actuator>{actuators}</actuator>
</mujoco>"""


def compile_model(xml: str, material: Material) -> mujoco.MjModel:
  spec = mujoco.MjSpec.from_string(xml)
  elasticity.apply_to_spec(spec, material, flex_name="object")
  return spec.compile()


def reference_mesh(m: mujoco.MjModel, flex: int = 0) -> TetMesh:
  """The flex's qpos0 vertices and elements, as MuJoCo's own elasticity sees them."""
  adr, num = m.flex_vertadr[flex], m.flex_vertnum[flex]
  nodes = m.flex_vert0[adr : adr + num] * 2.0 * m.flex_size[flex]
  eadr, enum = m.flex_elemdataadr[flex], m.flex_elemnum[flex]
  return TetMesh(nodes, m.flex_elem[eadr : eadr + 4 * enum].reshape(-1, 4))


def vertex_forces_to_qfrc(m: mujoco.MjModel, d: mujoco.MjData, forces: np.ndarray) -> np.ndarray:
  """Generalized forces of per-vertex world forces (vertices on slide joints)."""
  qfrc = np.zeros(m.nv)
  for v, b in enumerate(m.flex_vertbodyid[m.flex_vertadr[0] : m.flex_vertadr[0] + m.flex_vertnum[0]]):
    for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b]):
      assert m.jnt_type[j] == mujoco.mjtJoint.mjJNT_SLIDE
      qfrc[m.jnt_dofadr[j]] += forces[v] @ d.xaxis[j]
  return qfrc


def vertex_qpos_adr(m: mujoco.MjModel) -> np.ndarray:
  """qpos addresses (x, y, z) of each flex vertex's slide joints, shape (nvert, 3)."""
  out = []
  for b in m.flex_vertbodyid[: m.flex_vertnum[0]]:
    out.append([m.jnt_qposadr[j] for j in range(m.body_jntadr[b], m.body_jntadr[b] + 3)])
  return np.array(out)


def material(model: str | ElasticModel = "corotational", **kw) -> Material:
  return Material(model=model, **kw)
