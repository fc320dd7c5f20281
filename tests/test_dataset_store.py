"""Atomic result files: a writer killed mid-write leaves no partial file, and no debris once resumed."""

from __future__ import annotations

import os
import pathlib
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from mjdefgrasp import _files
from mjdefgrasp.dataset import store

from _study_small import child_pythonpath

WAIT = 300.0  # [s] for the child to import the package and reach its write: a guard against a hang
POLL = 0.05  # [s]


def _writer_stuck_in_write(target: pathlib.Path) -> subprocess.Popen:
  """A process inside atomic_write(target), its temporary half written, waiting to be killed."""
  code = textwrap.dedent(
    f"""
    import pathlib, time
    from mjdefgrasp._files import atomic_write

    def write(p):
      p.write_text("half")
      time.sleep(600)

    atomic_write(pathlib.Path({str(target)!r}), write)
    """
  )
  env = dict(os.environ, PYTHONPATH=child_pythonpath())
  process = subprocess.Popen([sys.executable, "-c", code], env=env)
  deadline = time.monotonic() + WAIT
  while not (target.parent / f".{target.name}.{process.pid}.tmp").exists():
    assert process.poll() is None and time.monotonic() < deadline, "the writer never started writing"
    time.sleep(POLL)
  return process


def test_killed_writer_leaves_old_file_and_next_write_removes_its_temporary(tmp_path):
  target = tmp_path / "results.parquet"
  target.write_text("finished before")
  killed = _writer_stuck_in_write(target)
  killed.send_signal(signal.SIGKILL)
  killed.wait()
  orphan = tmp_path / f".{target.name}.{killed.pid}.tmp"
  assert orphan.exists() and target.read_text() == "finished before"

  live = _writer_stuck_in_write(target)  # a writer still running keeps its temporary
  try:
    _files.atomic_write(target, lambda p: p.write_text("resumed"))
    assert target.read_text() == "resumed"
    assert not orphan.exists()
    assert (tmp_path / f".{target.name}.{live.pid}.tmp").exists()
  finally:
    live.kill()
    live.wait()
  assert sorted(p.name for p in tmp_path.iterdir()) == sorted([target.name, f".{target.name}.{live.pid}.tmp"])


def test_orphans_of_other_paths_and_foreign_names_are_kept(tmp_path):
  target = tmp_path / "a.h5"
  dead = subprocess.Popen([sys.executable, "-c", "pass"])
  dead.wait()
  kept = [tmp_path / f".b.h5.{dead.pid}.tmp", tmp_path / ".a.h5.notapid.tmp", tmp_path / f"a.h5.{dead.pid}.tmp"]
  for path in kept:
    path.write_text("x")
  orphan = tmp_path / f".a.h5.{dead.pid}.tmp"
  orphan.write_text("x")
  assert _files.remove_orphaned_temporaries(target) == [orphan]
  assert all(path.exists() for path in kept)


@pytest.mark.skipif(not pathlib.Path("/proc/self/stat").exists(), reason="needs /proc")
def test_temporary_of_an_unreaped_killed_writer_is_removed(tmp_path):
  # A SIGKILLed study's workers are adopted by PID 1; a container's PID 1 may never reap them.
  zombie = subprocess.Popen([sys.executable, "-c", "pass"])
  os.waitid(os.P_PID, zombie.pid, os.WEXITED | os.WNOWAIT)  # exited, not reaped: a zombie
  try:
    orphan = tmp_path / f".a.h5.{zombie.pid}.tmp"
    orphan.write_text("x")
    assert _files.remove_orphaned_temporaries(tmp_path / "a.h5") == [orphan]
  finally:
    zombie.wait()


def test_saved_grasp_round_trips_through_its_temporary(tmp_path):
  results = store.ResultStore(tmp_path, config_hash="h")
  arrays = {"stress": np.arange(6.0).reshape(2, 3)}
  results.save_grasp("unit", 7, {"grasp_id": 7, "status": "ok"}, arrays)
  assert results.finished("unit") == {7}
  rows, loaded = results.load_unit("unit")
  assert rows == [{"grasp_id": 7, "status": "ok"}]
  np.testing.assert_array_equal(loaded[0]["stress"], arrays["stress"])
  assert [p.name for p in (tmp_path / "partial" / "unit").iterdir()] == ["grasp_00007.npz"]
