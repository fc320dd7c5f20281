"""Primitives and user meshes → tetrahedra → MJCF: volumes, masses, quality, caching, settling."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import trimesh

from mjdefgrasp.material import PAPER_MODULI, ElasticModel, Material
from mjdefgrasp.mesh import primitives
from mjdefgrasp.mesh.source import load_object
from mjdefgrasp.scene import rigid
from mjdefgrasp.scene.build import build_scene
from mjdefgrasp.scene.load import load_model, load_spec, scene_info

GRIPPER_OPENING = 0.08  # [m]


@pytest.fixture(scope="module", params=list(primitives.PRIMITIVES))
def primitive(request):
  return load_object(request.param)


def test_nine_primitives():
  assert len(primitives.PRIMITIVES) == 9
  assert {"prism", "spheroid", "cup", "ring", "flask", "cylinder"} <= set(primitives.PRIMITIVES)


def test_primitive_volume_mass_and_quality(primitive):
  quality = primitive.quality
  assert quality.inverted == 0
  assert np.all(primitive.tet.signed_volumes > 0)
  assert abs(quality.volume_error) < 0.02, "tetrahedral volume within 2 % of the surface's"
  assert 200 <= quality.nodes <= 2500, "a few hundred to ~2,000 nodes for a hand-sized object"
  assert quality.min_dihedral_deg > 5.0
  # graspable by an 8 cm jaw across at least one axis
  assert np.ptp(primitive.tet.nodes, axis=0).min() < GRIPPER_OPENING

  material = Material(model=ElasticModel.STVK, density=1000.0)
  scene = build_scene(primitive, material)
  model = load_model(scene)
  flex_mass = model.body_subtreemass[0] - model.body_mass[model.body("platform").id]
  expected = material.density * primitive.tet.volume
  assert flex_mass == pytest.approx(expected, rel=1e-8)  # the XML carries 9 digits
  # lumped vertex masses put the simulated centre of mass at the tetrahedra's volume centroid
  # (flexcomp's equal shares put it 0.14 mm (spheroid) to 17 mm (cone) off it)
  node_mass = model.body_mass[model.flex_vertbodyid]
  volumes = primitive.tet.signed_volumes
  centroid = volumes @ primitive.tet.nodes[primitive.tet.tets].mean(axis=1) / volumes.sum()
  assert np.abs(node_mass @ primitive.tet.nodes / node_mass.sum() - centroid).max() < 1e-9
  assert np.all(node_mass > 0)
  assert model.nflex == 1 and model.flex_dim[0] == 3
  assert model.nflexvert == primitive.tet.num_nodes


def test_shipped_primitive_meshes_are_deterministic():
  a, b = load_object("cup"), load_object("cup")
  assert a.cached and b.cached
  np.testing.assert_array_equal(a.tet.nodes, b.tet.nodes)
  np.testing.assert_array_equal(a.tet.tets, b.tet.tets)


def test_every_primitive_uses_its_shipped_mesh_under_another_mesher_version(tmp_path, monkeypatch):
  import importlib.metadata

  from mjdefgrasp import _paths
  from mjdefgrasp.mesh import io

  real_version = importlib.metadata.version
  monkeypatch.setattr(importlib.metadata, "version", lambda name: "9.9.9" if name == "pytetwild" else real_version(name))
  folder = _paths.models_dir() / "primitives"
  for name in primitives.PRIMITIVES:
    loaded = load_object(name, cache_dir=tmp_path)
    shipped = io.load_tetmesh(folder / f"{name}.msh")
    assert loaded.cached, name
    np.testing.assert_array_equal(loaded.tet.nodes, shipped.nodes, err_msg=name)
    np.testing.assert_array_equal(loaded.tet.tets, shipped.tets, err_msg=name)
  assert not any(tmp_path.iterdir()), "no primitive was meshed again"


def test_user_mesh_cache_gives_identical_instant_rebuild(tmp_path):
  capsule = trimesh.creation.capsule(height=0.05, radius=0.02, count=[16, 16])
  path = tmp_path / "capsule.obj"
  capsule.export(path)
  first = load_object(path)
  second = load_object(path)
  assert not first.cached and second.cached
  assert second.mesh_seconds < 0.5 * max(first.mesh_seconds, 1e-3)
  np.testing.assert_array_equal(first.tet.nodes, second.tet.nodes)
  assert abs(first.quality.volume_error) < 0.02


def test_scene_file_round_trip(tmp_path):
  obj = load_object("prism")
  material = Material(model=ElasticModel.NEOHOOKEAN, young=2e6, poisson=0.35, density=900, friction=0.5)
  path = build_scene(obj, material).write(tmp_path / "scene.xml")
  info = scene_info(load_spec(path))
  assert info.material == material
  assert info.object_name == "prism"
  spec = load_spec(path)
  assert spec.flexes[0].elastic3d == 1, "Neo-Hookean is applied through MjSpec on load"
  lumped = spec.compile()
  share = obj.tet.lumped_node_volumes()
  np.testing.assert_allclose(lumped.body_mass[lumped.flex_vertbodyid], 900 * share, rtol=1e-6)  # node positions: 9 digits
  # and the plain MuJoCo loader opens the file too, with flexcomp's equal vertex masses
  model = mujoco.MjModel.from_xml_path(str(path))
  assert model.nflexvert == obj.tet.num_nodes
  assert model.flex_damping[0] == pytest.approx(material.damping)
  assert np.ptp(model.body_mass[model.flex_vertbodyid]) == 0.0
  assert model.body_mass[model.flex_vertbodyid].sum() == pytest.approx(900 * share.sum(), rel=1e-8)


def _rest_penetration(config) -> float:
  """Mean depth [m] of the settled prism's contacts with the platform (MuJoCo C's settle phase)."""
  from mjdefgrasp.backends import mujoco_c
  from mjdefgrasp.protocol.config import ProtocolConfig

  gm = mujoco_c.prepare(build_scene(load_object("prism"), Material(), config=config), ProtocolConfig())
  data = mujoco.MjData(gm.model)
  mujoco.mj_setState(gm.model, data, gm.settled_state, mujoco.mjtState.mjSTATE_INTEGRATION)
  mujoco.mj_forward(gm.model, data)
  on_platform = [k for k in range(data.ncon) if gm.platform_geom in data.contact.geom[k]]
  assert on_platform, "the settled prism rests on the platform"
  return -float(np.mean(data.contact.dist[on_platform]))


def test_scene_at_another_timestep_keeps_its_contacts_as_stiff(tmp_path):
  import dataclasses

  from mjdefgrasp.errors import InputError
  from mjdefgrasp.scene.build import SceneConfig

  # Up to timeconst * dampratio the discrete integrator honours the contact spring: 2 ms keeps it.
  config = SceneConfig().with_timestep(2e-3)
  assert (config.contact_solref, config.contact_solimp) == (SceneConfig().contact_solref, SceneConfig().contact_solimp)
  assert SceneConfig().with_timestep(1e-3) == SceneConfig()
  assert config.with_timestep(None) is config
  model = load_model(build_scene(load_object("prism"), Material(), config=config).write(tmp_path / "scene.xml"))
  assert model.opt.timestep == pytest.approx(2e-3)
  assert model.flex_solref[0] == pytest.approx([2e-3, 1.0])
  # The object rests as deep in the platform at 2 ms as at 1 ms; scaling the time constant with the
  # step (4 ms, 4x softer) would sink it several times deeper.
  at_1ms, at_2ms = _rest_penetration(SceneConfig()), _rest_penetration(config)
  scaled = _rest_penetration(dataclasses.replace(config, contact_solref=(4e-3, 1.0)))
  assert at_2ms == pytest.approx(at_1ms, rel=0.1)
  assert scaled > 2.5 * at_1ms
  # Past it the time constant becomes the step and each bound's 1 - d shrinks by the square of the
  # raise, so a_u (1 - d) timeconst^2 stays; dmax is already at MuJoCo's cap.
  longer = SceneConfig().with_timestep(4e-3)
  assert longer.contact_solref == pytest.approx((4e-3, 1.0))
  assert longer.contact_solimp == pytest.approx((1 - 0.05 / 4, mujoco.mjMAXIMP, 0.001, 0.5, 2.0))
  with pytest.raises(InputError, match="timestep"):
    SceneConfig().with_timestep(-1e-3)


def test_large_mesh_goes_to_gmsh_side_file(tmp_path):
  from mjdefgrasp.scene.build import SceneConfig

  obj = load_object("prism")
  scene = build_scene(obj, Material(model=ElasticModel.STVK), config=SceneConfig(gmsh_min_nodes=10))
  assert 'type="gmsh"' in scene.xml and "object_tet.msh" in scene.assets
  path = scene.write(tmp_path / "big.xml")
  model = mujoco.MjModel.from_xml_path(str(path))
  assert model.nflexvert == obj.tet.num_nodes


def test_rigid_twin_covers_the_object():
  obj = load_object("cup")
  parts = rigid.convex_parts(obj.surface)
  assert 1 < len(parts) <= 16
  assert all(p.is_convex and p.is_watertight for p in parts)
  # every surface point of the cup lies inside (or on) some convex part
  points = obj.surface.sample(500, seed=0)
  inside = np.zeros(len(points), dtype=bool)
  for part in parts:
    inside |= part.nearest.signed_distance(points) > -2e-3
  assert inside.mean() > 0.97
  model = load_model(build_scene(obj, Material(model=ElasticModel.RIGID)))
  body = model.body("object")
  assert model.body_mass[body.id] == pytest.approx(1000 * obj.tet.volume, rel=0.01)


@pytest.mark.parametrize("young", PAPER_MODULI)
def test_object_settles_on_platform(young):
  obj = load_object("prism")
  model = load_model(build_scene(obj, Material(young=young)))
  data = mujoco.MjData(model)
  mujoco.mj_forward(model, data)
  node_mass = model.body_mass[model.flex_vertbodyid]
  com0 = node_mass @ data.flexvert_xpos / node_mass.sum()
  steps = int(round(1.0 / model.opt.timestep))
  for _ in range(steps):
    mujoco.mj_step(model, data)
  assert np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.flexvert_xpos))
  assert np.linalg.norm(node_mass @ data.flexvert_xpos / node_mass.sum() - com0) < 5e-3
  # resting, not falling: on the platform (within the contact softness) and nearly still
  assert data.flexvert_xpos[:, 2].min() > -2e-3
  assert np.abs(data.qvel).max() < 0.05
