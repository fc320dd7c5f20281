"""Tetrahedral and surface mesh files: round trips and malformed input."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from mjdefgrasp.errors import InputError
from mjdefgrasp.mesh import io
from mjdefgrasp.mesh.source import load_object
from mjdefgrasp.tetra.tetmesh import TetMesh, boundary_faces, oriented, signed_volumes


@pytest.fixture(scope="module")
def prism_tet() -> TetMesh:
  return load_object("prism").tet


@pytest.mark.parametrize("suffix", [".msh", ".mesh", ".tet"])
def test_tet_formats_round_trip_nodes(tmp_path, prism_tet, suffix):
  path = io.save_tetmesh(prism_tet, tmp_path / f"object{suffix}")
  back = io.load_tetmesh(path)
  np.testing.assert_array_equal(back.nodes, prism_tet.nodes)
  np.testing.assert_array_equal(back.tets, prism_tet.tets)


def test_defgraspsim_tet_layout(tmp_path):
  # DefGraspSim's .tet: comment header, then "v x y z" and "t i j k l" (zero-based) lines.
  path = tmp_path / "one.tet"
  path.write_text("# Tetrahedral mesh generated using\n# 4 vertices\n# 1 tetrahedra\n"
                  "v 0 0 0\nv 0.01 0 0\nv 0 0.01 0\nv 0 0 0.01\nt 0 2 1 3\n")
  mesh = io.load_tetmesh(path)
  assert mesh.num_nodes == 4 and mesh.num_elements == 1
  # the file's element is negatively oriented; loading reorders it
  assert mesh.signed_volumes[0] == pytest.approx(1e-6 / 6)


def test_orientation_and_boundary_of_a_cube():
  cube = trimesh.creation.box(extents=(1, 1, 1))
  nodes = np.vstack([cube.vertices, [[0, 0, 0]]])
  # a fan of tetrahedra from the centre to every surface triangle, with mixed orientation
  tets = np.c_[np.full(len(cube.faces), 8), cube.faces]
  tets[::2] = tets[::2][:, [0, 2, 1, 3]]
  fixed = oriented(nodes, tets)
  assert np.all(signed_volumes(nodes, fixed) > 0)
  faces = boundary_faces(fixed)
  assert len(faces) == 12
  surface = trimesh.Trimesh(nodes, faces)
  assert surface.is_watertight and surface.volume == pytest.approx(1.0)


@pytest.mark.parametrize(
  "content, message",
  [
    ("v 0 0 0\nv 1 0 0\nt 0 1 2 3\n", "refers to node"),
    ("v 0 0\n", "malformed"),
    ("q 1 2 3\n", "malformed"),
    ("v 0 0 0\n", "no tetrahedra"),
    ("v nan 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nt 0 1 2 3\n", "NaN"),
  ],
)
def test_malformed_tet_files(tmp_path, content, message):
  path = tmp_path / "bad.tet"
  path.write_text(content)
  with pytest.raises(InputError, match=message):
    io.load_tetmesh(path)


def test_garbage_msh_is_an_input_error(tmp_path):
  path = tmp_path / "bad.msh"
  path.write_text("$MeshFormat\nthis is not gmsh\n")
  with pytest.raises(InputError, match="cannot read"):
    io.load_tetmesh(path)


def test_surface_formats_load(tmp_path):
  box = trimesh.creation.box(extents=(0.04, 0.05, 0.06))
  for suffix in (".obj", ".stl", ".ply", ".off", ".glb"):
    path = tmp_path / f"box{suffix}"
    box.export(path)
    obj = load_object(path)
    assert obj.tet.volume == pytest.approx(0.04 * 0.05 * 0.06, rel=0.02), suffix


def test_dense_surface_is_decimated_for_the_asked_element_size():
  from mjdefgrasp.mesh import check

  dense = trimesh.creation.icosphere(subdivisions=6, radius=0.03)  # 81,920 faces
  default, _ = check.prepare_surface(dense.copy(), notices=[])
  finer, _ = check.prepare_surface(dense.copy(), notices=[], relative_element_size=0.03)
  # 8 faces per element area at edge 0.1 (default) or 0.03 × the 10.4 cm diagonal: 837 (raised to
  # the 2,000 floor) and 9,290 faces
  assert len(default.faces) <= 1.1 * check.MIN_SIMPLIFIED_FACES
  assert 0.8 * 9290 <= len(finer.faces) <= 1.2 * 9290
