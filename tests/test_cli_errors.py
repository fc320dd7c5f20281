"""Every bad input gets one line on stderr and exit code 2, never a traceback."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from mjdefgrasp.cli.main import main


def _run(capsys, argv):
  code = main(argv)
  err = capsys.readouterr().err.strip().splitlines()
  return code, err


def _write(path, mesh):
  mesh.export(path)
  return str(path)


def _nan_obj(tmp_path):
  path = tmp_path / "nan.obj"
  path.write_text("v 0 0 0\nv nan 0 0\nv 0 0.05 0\nv 0 0 0.05\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
  return str(path)


def _flat_obj(tmp_path):
  path = tmp_path / "flat.obj"
  path.write_text("v 0 0 0\nv 0.05 0 0\nv 0 0.05 0\nv 0.05 0.05 0\nf 1 2 3\nf 2 4 3\nf 1 3 2\nf 2 3 4\n")
  return str(path)


def _open_sphere(tmp_path):
  # a hole of six triangles: larger than the single-triangle holes repair may close
  sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.02)
  sphere.update_faces(np.arange(len(sphere.faces)) >= 6)
  return _write(tmp_path / "open.stl", sphere)


def _file(path, content):
  if isinstance(content, bytes):
    path.write_bytes(content)
  else:
    path.write_text(content)
  return str(path)


BAD_OBJECTS = {
  "empty file": lambda p: _file(p / "empty.obj", ""),
  "unreadable file": lambda p: _file(p / "junk.stl", b"\x00\xffnot an stl at all\x01" * 3),
  "unknown format": lambda p: _file(p / "object.xyz", "1 2 3"),
  "unknown primitive": lambda p: "dodecahedron",
  "missing file": lambda p: str(p / "nope.obj"),
  "nan vertices": _nan_obj,
  "zero volume": _flat_obj,
  "not watertight": _open_sphere,
  "millimetres": lambda p: _write(p / "mm.stl", trimesh.creation.box(extents=(40, 50, 60))),
  "too small": lambda p: _write(p / "tiny.stl", trimesh.creation.box(extents=(0.001, 0.002, 0.001))),
  "mesher cannot fill": lambda p: _write(p / "thin.stl", trimesh.creation.box(extents=(0.05, 0.05, 2e-6))),
}


@pytest.mark.parametrize("case", list(BAD_OBJECTS))
def test_bad_object_one_line_exit_2(tmp_path, capsys, case):
  obj = BAD_OBJECTS[case](tmp_path)
  code, err = _run(capsys, ["build", obj, "-o", str(tmp_path / "scene.xml"), "--no-cache"])
  assert code == 2, case
  assert len(err) == 1 and err[0].startswith("mjdefgrasp: error:"), err
  assert not (tmp_path / "scene.xml").exists()


@pytest.mark.parametrize(
  "option, value, words",
  [
    ("--young", "0", "Young"),
    ("--young", "-2e5", "Young"),
    ("--poisson", "0.5", "Poisson"),
    ("--poisson", "-0.1", "Poisson"),
    ("--density", "0", "density"),
    ("--friction", "-0.1", "friction"),
    ("--material", "jelly", "material model"),
    ("--element-size", "-1", "element-size"),
    ("--scale", "0", "scale"),
  ],
)
def test_bad_material_and_options(tmp_path, capsys, option, value, words):
  target = "prism" if option != "--scale" else _write(tmp_path / "box.stl", trimesh.creation.box(extents=(0.04, 0.04, 0.04)))
  code, err = _run(capsys, ["build", target, "-o", str(tmp_path / "s.xml"), f"{option}={value}"])
  assert code == 2
  assert len(err) == 1 and words in err[0], err


def test_bad_input_on_the_warp_backend_is_one_line_with_nothing_of_warp_s(tmp_path):
  # a subprocess: Warp's native library writes to file descriptor 2 directly, past capsys
  missing = tmp_path / "missing.stl"
  proc = subprocess.run([sys.executable, "-m", "mjdefgrasp", "eval", str(missing), "--backend", "warp", "--device", "cpu", "--quiet"],
                        capture_output=True, text=True, timeout=120)
  assert proc.returncode == 2, proc.stderr
  assert proc.stderr.splitlines() == [f"mjdefgrasp: error: {missing}: no such file"], proc.stderr
  assert proc.stdout == ""  # no greeting from Warp


def test_rigid_object_on_the_warp_backend_names_the_backend_that_runs_it(tmp_path, capsys):
  out = tmp_path / "out"
  code, err = _run(capsys, ["eval", "prism", "--material", "rigid", "--backend", "warp", "--out", str(out), "--quiet"])
  assert code == 2
  assert len(err) == 1 and "use --backend mujoco for a rigid object" in err[0], err
  assert not out.exists()  # refused before anything was set up


@pytest.mark.parametrize("case", ["beside", "in millimetres", "one of two"])
def test_grasp_file_that_misses_the_object_one_line_exit_2(tmp_path, capsys, case):
  from test_pickup import BESIDE, CENTRED, TOP_DOWN

  poses = {
    "beside": BESIDE[None],
    "in millimetres": np.r_[1000 * CENTRED[:3], TOP_DOWN][None],
    "one of two": np.stack([CENTRED, np.r_[0.0, 0.0, 0.3, TOP_DOWN]]),
  }[case]
  path = tmp_path / "grasps.npy"
  np.save(path, poses)
  out = tmp_path / "out"
  code, err = _run(capsys, ["eval", "prism", "--grasp-file", str(path), "--out", str(out), "--quiet"])
  assert code == 2
  missed = len(poses) - (case == "one of two")
  assert len(err) == 1 and f"{missed} of {len(poses)} grasps have no part of prism between the fingers" in err[0], err
  assert not (out / "results.parquet").exists()


def _afile(tmp_path):
  return _file(tmp_path / "afile", "not a folder")


BAD_COMMANDS = {
  # paths the file system refuses (a file where a folder must be, a folder where a file must be)
  "build into a file's folder": lambda p: ["build", "prism", "-o", f"{_afile(p)}/s.xml"],
  "build onto a folder": lambda p: ["build", "prism", "-o", str((p / "d.xml").mkdir() or p / "d.xml")],
  "build --save-tet format": lambda p: ["build", "prism", "-o", str(p / "s.xml"), "--save-tet", str(p / "s.foo")],
  "analyze a missing folder": lambda p: ["analyze", "--no-renders", str(p / "nope")],
  "analyze a file": lambda p: ["analyze", "--no-renders", _afile(p)],
  "report into a file's folder": lambda p: ["report", "--no-renders", str(p / "nope"), "-o", f"{_afile(p)}/r.html"],
  "eval --seed": lambda p: ["eval", "prism", "--seed", "-1", "--out", str(p / "out")],
  "eval --tests empty": lambda p: ["eval", "prism", "--tests", "", "--out", str(p / "out")],
  "eval --young twice": lambda p: ["eval", "prism", "--young", "2e5,2e5", "--out", str(p / "out")],
  "eval --warp-tolerance inf": lambda p: ["eval", "prism", "--warp-tolerance", "inf", "--out", str(p / "out")],
  "study folder": lambda p: ["study", str((p / "s.toml").mkdir() or p / "s.toml"), "--dry-run"],
  "study binary": lambda p: ["study", _file(p / "s.toml", b"\x89PNG\r\n\x00\xff"), "--dry-run"],
}


@pytest.mark.parametrize("case", list(BAD_COMMANDS))
def test_bad_command_one_line_exit_2_and_nothing_written(tmp_path, capsys, case):
  argv = BAD_COMMANDS[case](tmp_path)
  before = sorted(tmp_path.rglob("*"))
  code, err = _run(capsys, argv)
  assert code == 2, (case, err)
  assert len(err) == 1 and err[0].startswith("mjdefgrasp: error:"), err
  assert sorted(tmp_path.rglob("*")) == before, case  # no scene, analysis folder or results left


def test_millimetre_file_builds_with_scale(tmp_path, capsys):
  path = _write(tmp_path / "mm.stl", trimesh.creation.box(extents=(40, 50, 60)))
  code = main(["build", path, "-o", str(tmp_path / "s.xml"), "--scale", "0.001", "--material", "stvk"])
  assert code == 0 and (tmp_path / "s.xml").exists()


def test_dense_mesh_is_simplified_with_notice(tmp_path, capsys):
  path = _write(tmp_path / "dense.ply", trimesh.creation.icosphere(subdivisions=6, radius=0.03))  # 81,920 faces
  code = main(["build", path, "-o", str(tmp_path / "s.xml"), "--material", "stvk"])
  err = capsys.readouterr().err
  assert code == 0
  assert "simplified" in err


def test_console_script_exit_code_without_traceback(tmp_path):
  proc = subprocess.run(
    [sys.executable, "-m", "mjdefgrasp", "build", "prism", "-o", str(tmp_path / "s.xml"), "--poisson", "0.7"],
    capture_output=True,
    text=True,
  )
  assert proc.returncode == 2
  assert "Traceback" not in proc.stderr
  assert len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("value", ["0", "-0.002", "inf", "nan"])
def test_bad_timestep_one_line_exit_2_and_nothing_written(tmp_path, capsys, value):
  code, err = _run(capsys, ["eval", "prism", f"--timestep={value}", "--out", str(tmp_path / "out"), "--quiet"])
  assert code == 2
  assert len(err) == 1 and "timestep" in err[0], err
  assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
  "option, value", [("warp-tolerance", "0"), ("warp-tolerance", "-1e-4"), ("warp-iterations", "0"), ("warp-iterations", "-3"),
                    ("warp-tolerance", "fast"), ("warp-iterations", "2.5")]  # a number or 'scene' only
)
def test_bad_warp_solver_setting(tmp_path, capsys, option, value):
  code, err = _run(capsys, ["eval", "prism", "--backend", "warp", "--device", "cpu", f"--{option}={value}",
                            "--out", str(tmp_path / "out"), "--quiet"])
  assert code == 2
  assert len(err) == 1 and option in err[0], err
  assert not (tmp_path / "out" / "results.parquet").exists()


def test_object_that_topples_on_the_platform_one_line_exit_2(tmp_path, capsys):
  # A capsule standing tilted on a rounded end falls over while it settles (tests/test_settle.py).
  capsule = trimesh.creation.capsule(height=0.05, radius=0.018, count=[16, 16])
  capsule.apply_transform(trimesh.transformations.rotation_matrix(np.radians(5.0), (1.0, 0.0, 0.0)))
  path = _write(tmp_path / "capsule.stl", capsule)
  out = tmp_path / "out"
  code, err = _run(capsys, ["eval", path, "--grasps", "1", "--tests", "pickup", "--out", str(out), "--quiet"])
  assert code == 2
  assert len(err) == 1 and "turned" in err[0] and "pose it rests in" in err[0], err
  assert not list(out.rglob("*.parquet"))


def _closed_port() -> int:
  # a port just given up by this process: nothing listens there
  import socket

  with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    return s.getsockname()[1]


@pytest.mark.parametrize("address", ["bogus:99999", "closed local port"])
def test_study_on_an_unreachable_ray_address_fails_fast_and_writes_nothing(tmp_path, address):
  address = f"127.0.0.1:{_closed_port()}" if address == "closed local port" else address
  config = _file(tmp_path / "study.toml", f'objects = ["prism"]\nmoduli = [2e5]\ngrasps = 1\nout = "{tmp_path / "results"}"\n')
  # a subprocess, so that Ray's endless connect (the defect this guards against) fails the test rather than blocks it
  proc = subprocess.run(
    [sys.executable, "-m", "mjdefgrasp", "study", config, "--ray", address, "--quiet"], capture_output=True, text=True, timeout=60
  )
  err = proc.stderr.strip().splitlines()
  assert proc.returncode == 2, proc.stderr
  assert len(err) == 1 and err[0].startswith(f"mjdefgrasp: error: --ray {address}:"), err
  assert sorted(tmp_path.rglob("*")) == [tmp_path / "study.toml"]


@pytest.mark.parametrize("case", ["RAY_ADDRESS unreachable", "no cluster running"])
def test_study_on_ray_auto_without_a_cluster_fails_fast_and_writes_nothing(tmp_path, tmp_path_factory, case):
  config = _file(tmp_path / "study.toml", f'objects = ["prism"]\nmoduli = [2e5]\ngrasps = 1\nout = "{tmp_path / "results"}"\n')
  # RAY_TMPDIR: where ray.init(address="auto") looks for a cluster of this machine; an empty one,
  # so that a cluster another test started is not found
  env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"} | {"RAY_TMPDIR": str(tmp_path_factory.mktemp("ray"))}
  expected = "mjdefgrasp: error: --ray auto: no Ray cluster runs on this machine"
  if case == "RAY_ADDRESS unreachable":
    env["RAY_ADDRESS"] = f"127.0.0.1:{_closed_port()}"
    expected = f"mjdefgrasp: error: --ray auto (RAY_ADDRESS={env['RAY_ADDRESS']}): no Ray cluster can be reached there"
  proc = subprocess.run(
    [sys.executable, "-m", "mjdefgrasp", "study", config, "--ray", "auto", "--quiet"], capture_output=True, text=True, timeout=60, env=env
  )
  err = proc.stderr.strip().splitlines()
  assert proc.returncode == 2, proc.stderr
  assert len(err) == 1 and err[0].startswith(expected), err
  assert sorted(tmp_path.rglob("*")) == [tmp_path / "study.toml"]


def test_study_dry_run_checks_the_ray_address(tmp_path, capsys):
  address = f"127.0.0.1:{_closed_port()}"
  config = _file(tmp_path / "study.toml", f'objects = ["prism"]\nmoduli = [2e5]\ngrasps = 1\nout = "{tmp_path / "results"}"\n')
  code, err = _run(capsys, ["study", config, "--ray", address, "--dry-run", "--quiet"])
  assert code == 2
  assert len(err) == 1 and err[0].startswith(f"mjdefgrasp: error: --ray {address}: no Ray cluster can be reached there"), err
  assert sorted(tmp_path.rglob("*")) == [tmp_path / "study.toml"]


@pytest.mark.parametrize("command", ["analyze", "report"])
@pytest.mark.parametrize("again", ["same path", "path through a link", "path with a dot"])
def test_results_folder_given_twice_one_line_exit_2_and_nothing_written(tmp_path, capsys, command, again):
  from mjdefgrasp.analysis.synthetic import SyntheticConfig, write_synthetic_results

  results = str(write_synthetic_results(tmp_path / "results", SyntheticConfig(object_name="prism", moduli=(2e5,), num_grasps=10)))
  if again == "path through a link":
    (tmp_path / "link").symlink_to(results, target_is_directory=True)
  second = {"same path": results, "path through a link": str(tmp_path / "link"), "path with a dot": f"{results}/."}[again]
  output = ["-o", str(tmp_path / "report.html")] if command == "report" else []
  before = sorted(tmp_path.rglob("*"))
  # few small forests: without the check the analysis runs, and should not take long to
  code, err = _run(capsys, [command, results, second, "--trees", "2", "--seeds", "1", "--no-renders", *output])
  assert code == 2
  named = results if second == results else f"{results} and {second}"
  assert err == [f"mjdefgrasp: error: {named}: the same results directory given twice; give each once"], err
  assert sorted(tmp_path.rglob("*")) == before


def _box(extents, at=(0.0, 0.0, 0.0)):
  box = trimesh.creation.box(extents=extents)
  box.apply_translation(at)
  return box


@pytest.mark.parametrize("name", ["two.stl", "two.obj"])
def test_mesh_of_two_disjoint_bodies_one_line_exit_2(tmp_path, capsys, name):
  cube = (0.04, 0.04, 0.04)
  path = _write(tmp_path / name, trimesh.util.concatenate([_box(cube), _box(cube, at=(0.06, 0.0, 0.0))]))
  code, err = _run(capsys, ["build", path, "-o", str(tmp_path / "scene.xml"), "--no-cache"])
  assert code == 2
  assert err == [f"mjdefgrasp: error: {path}: mesh has 2 disjoint bodies; give one object per mesh"], err
  assert not (tmp_path / "scene.xml").exists()


@pytest.mark.parametrize("suffix", [".msh", ".mesh", ".tet"])
def test_tetrahedral_mesh_of_two_disjoint_bodies_one_line_exit_2(tmp_path, capsys, suffix):
  from mjdefgrasp.mesh import io
  from mjdefgrasp.tetra.tetmesh import TetMesh, structured_box

  cube = structured_box((0.04, 0.04, 0.04), (2, 2, 2))
  # a second cube touching the first face to face, its nodes its own: two bodies in the FEM
  two = TetMesh(np.vstack([cube.nodes, cube.nodes + (0.04, 0.0, 0.0)]), np.vstack([cube.tets, cube.tets + cube.num_nodes]))
  path = str(io.save_tetmesh(two, tmp_path / f"two{suffix}"))
  code, err = _run(capsys, ["build", path, "-o", str(tmp_path / "scene.xml")])
  assert code == 2
  assert err == [f"mjdefgrasp: error: {path}: mesh has 2 disjoint bodies (element groups sharing no node); give one object per mesh"], err
  assert not (tmp_path / "scene.xml").exists()
  assert structured_box((0.08, 0.04, 0.04), (4, 2, 2)).num_bodies == 1  # the same cubes joined


def test_surface_meshed_into_two_bodies_one_line_exit_2(tmp_path, capsys):
  # a peg through a ring, not touching it: the shells' boxes overlap, so the surface check takes
  # them for one body (as it must a cavity's wall); the mesher's tetrahedra form two
  ring = trimesh.creation.torus(major_radius=0.03, minor_radius=0.01)
  peg = trimesh.creation.cylinder(radius=0.008, height=0.06)
  path = _write(tmp_path / "peg_in_ring.stl", trimesh.util.concatenate([ring, peg]))
  code, err = _run(capsys, ["build", path, "-o", str(tmp_path / "scene.xml"), "--no-cache"])
  assert code == 2
  assert err == [f"mjdefgrasp: error: {path}: mesh has 2 disjoint bodies (parts inside or through one another, not touching); give one object per mesh"], err
  assert not (tmp_path / "scene.xml").exists()


def _box_with_cavity():
  cavity = _box((0.03, 0.03, 0.03))
  cavity.invert()
  return trimesh.util.concatenate([_box((0.04, 0.04, 0.04)), cavity])


@pytest.mark.parametrize("case", ["flask", "box with a cavity", "crossing boxes"])
def test_one_body_of_several_shells_is_not_refused(tmp_path, case):
  # the counterpart: a cavity's wall (the built-in flask has one) or overlapping parts are one body
  from mjdefgrasp.mesh import check, primitives
  from mjdefgrasp.mesh.source import load_object

  mesh = {
    "flask": primitives.make_primitive("flask"),
    "box with a cavity": _box_with_cavity(),
    "crossing boxes": trimesh.util.concatenate([_box((0.08, 0.02, 0.02)), _box((0.02, 0.08, 0.02))]),
  }[case]
  surface, _ = check.prepare_surface(mesh, source=case)
  assert len(surface.split(only_watertight=False)) == 2 and check.body_count(surface) == 1
  # and meshed, one body of tetrahedra (the flask from its shipped mesh; overlapping shells count
  # their shared volume twice, which the mesher's volume check refuses first)
  if case == "flask":
    assert load_object("flask").tet.num_bodies == 1
  elif case == "box with a cavity":
    assert load_object(_write(tmp_path / "shells.stl", mesh), use_cache=False).tet.num_bodies == 1


def test_study_on_ray_without_ray_installed_one_line_exit_2_and_nothing_written(tmp_path, capsys, monkeypatch):
  monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` then fails, as where it is not installed
  config = _file(tmp_path / "study.toml", f'objects = ["prism"]\nmoduli = [2e5]\ngrasps = 1\nout = "{tmp_path / "results"}"\n')
  code, err = _run(capsys, ["study", config, "--ray", "auto", "--quiet"])
  assert code == 2
  assert err == ["mjdefgrasp: error: --ray needs Ray: pip install 'mjdefgrasp[ray]'"], err
  assert sorted(tmp_path.rglob("*")) == [tmp_path / "study.toml"]
