"""Grasp files: round trips for .h5/.hdf5, .npy and .csv, and one-line errors for malformed files."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from mjdefgrasp.errors import InputError
from mjdefgrasp.grasps import rotation
from mjdefgrasp.grasps.io import load_grasps, save_grasps
from mjdefgrasp.grasps.pose import GraspSet


def _grasps(n: int = 12, seed: int = 0) -> GraspSet:
  rng = np.random.default_rng(seed)
  poses = np.concatenate([rng.normal(size=(n, 3)) * 0.05,
                          rotation.quat_canonical(rng.normal(size=(n, 4)))], axis=1)
  return GraspSet(poses=poses, contact_points=rng.normal(size=(n, 2, 3)) * 0.02,
                  jaw_width=rng.uniform(0.01, 0.07, size=n))


@pytest.mark.parametrize("suffix", [".h5", ".hdf5", ".npy", ".csv", ".CSV"])
def test_round_trip_is_exact(tmp_path, suffix):
  grasps = _grasps()
  path = tmp_path / f"grasps{suffix}"
  save_grasps(grasps, path)
  back = load_grasps(path)
  np.testing.assert_array_equal(back.poses, grasps.poses)


def test_hdf5_keeps_metadata_and_uses_defgraspsim_layout(tmp_path):
  grasps = _grasps()
  path = tmp_path / "g.h5"
  save_grasps(grasps, path)
  with h5py.File(path, "r") as f:
    assert f["poses"].shape == (12, 7)
    assert f["poses"].dtype == np.float64
  back = load_grasps(path)
  np.testing.assert_array_equal(back.contact_points, grasps.contact_points)
  np.testing.assert_array_equal(back.jaw_width, grasps.jaw_width)


def test_reads_defgraspsim_file_and_normalises(tmp_path):
  # A DefGraspSim-style file: float32 poses only, quaternions slightly off unit norm, qw < 0.
  poses = np.array([[0.01, 0.02, 0.1, -0.7071, 0.0, 0.7071, 0.0],
                    [0.0, 0.0, 0.12, 1.0005, 0.0, 0.0, 0.0]], dtype=np.float32)
  path = tmp_path / "defgraspsim.h5"
  with h5py.File(path, "w") as f:
    f.create_dataset("poses", data=poses)
  grasps = load_grasps(path)
  np.testing.assert_allclose(np.linalg.norm(grasps.quats, axis=1), 1.0, atol=1e-15)
  assert np.all(grasps.quats[:, 0] >= 0)
  np.testing.assert_allclose(grasps.quats[0], [0.70710678, 0.0, -0.70710678, 0.0], atol=1e-4)
  assert grasps.contact_points is None


def test_csv_without_header_and_with_comments(tmp_path):
  path = tmp_path / "g.csv"
  path.write_text("# two grasps\n0.1, 0.2, 0.3, 1, 0, 0, 0\n\n0,0,0.1,0,1,0,0\n")
  grasps = load_grasps(path)
  np.testing.assert_array_equal(grasps.poses, [[0.1, 0.2, 0.3, 1, 0, 0, 0], [0, 0, 0.1, 0, 1, 0, 0]])


def _write_h5(path, **datasets):
  with h5py.File(path, "w") as f:
    for name, data in datasets.items():
      f.create_dataset(name, data=data)


def _write(path, kind, data):
  if kind == "npy":
    np.save(path, data)
  elif kind == "h5":
    _write_h5(path, poses=data)
  else:
    np.savetxt(path, np.atleast_2d(data), delimiter=",")


GOOD_ROW = [0.0, 0.0, 0.1, 1.0, 0.0, 0.0, 0.0]


@pytest.mark.parametrize("kind", ["npy", "h5", "csv"])
@pytest.mark.parametrize("data, match", [
    (np.zeros((4, 6)), r"shape|expected 7"),
    (np.array([GOOD_ROW[:3] + [np.nan] + GOOD_ROW[4:]]), "NaN"),
    (np.array([GOOD_ROW[:3] + [np.inf] + GOOD_ROW[4:]]), "NaN"),
    (np.array([GOOD_ROW[:3] + [1.01, 0, 0, 0]]), "norm"),
])
def test_malformed_contents(tmp_path, kind, data, match):
  path = tmp_path / f"bad.{kind}"
  _write(path, kind, data)
  with pytest.raises(InputError, match=match) as info:
    load_grasps(path)
  _assert_one_line(info.value, path)


@pytest.mark.parametrize("kind", ["npy", "h5", "csv"])
def test_empty(tmp_path, kind):
  path = tmp_path / f"empty.{kind}"
  if kind == "csv":
    path.write_text("px,py,pz,qw,qx,qy,qz\n")
  else:
    _write(path, kind, np.zeros((0, 7)))
  with pytest.raises(InputError, match=r"empty|no grasp rows") as info:
    load_grasps(path)
  _assert_one_line(info.value, path)


@pytest.mark.parametrize("name, writer, match", [
    ("missing.h5", lambda p: _write_h5(p, grasps=np.array([GOOD_ROW])), "no dataset 'poses'.*grasps"),
    ("group.h5", lambda p: h5py.File(p, "w").create_group("poses").file.close(), "no dataset"),
    ("garbage.h5", lambda p: p.write_bytes(b"not hdf5 at all\n"), "not a readable HDF5"),
    ("garbage.npy", lambda p: p.write_bytes(b"\x00\x01junk"), "not a readable .npy"),
    ("pickled.npy", lambda p: np.save(p, np.array([{"a": 1}], dtype=object)), "not a readable .npy"),
    ("strings.h5", lambda p: _write_h5(p, poses=np.array([b"abc"])), "not numbers"),
    ("header.csv", lambda p: p.write_text("x,y,z,a,b,c,d\n0,0,0,1,0,0,0\n"), "header"),
    ("word.csv", lambda p: p.write_text("0,0,0,1,0,0,0\n0,0,zero,1,0,0,0\n"), "line 2: not a number"),
    ("short.csv", lambda p: p.write_text("0,0,0,1,0,0,0\n0,0,0,1,0,0\n"), "line 2: expected 7"),
    ("binary.csv", lambda p: p.write_bytes(b"\xff\xfe\x00"), "not a readable text"),
])
def test_malformed_files(tmp_path, name, writer, match):
  path = tmp_path / name
  writer(path)
  with pytest.raises(InputError, match=match) as info:
    load_grasps(path)
  _assert_one_line(info.value, path)


def test_unknown_extension_and_missing_file(tmp_path):
  with pytest.raises(InputError, match="unknown extension '.txt'"):
    load_grasps(tmp_path / "grasps.txt")
  with pytest.raises(InputError, match="unknown extension"):
    save_grasps(_grasps(), tmp_path / "grasps.json")
  with pytest.raises(InputError, match="does not exist"):
    load_grasps(tmp_path / "absent.npy")


def test_error_exit_code_is_two():
  assert InputError.exit_code == 2


def _assert_one_line(error: InputError, path) -> None:
  message = str(error)
  assert "\n" not in message
  assert str(path) in message
