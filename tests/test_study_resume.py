"""A study killed with SIGKILL after its first unit resumes to exactly an uninterrupted run's dataset."""

from __future__ import annotations

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest

from mjdefgrasp.dataset import study

from _study_small import UNITS, assert_same_dataset, child_pythonpath, dataset, write_study

KILL_TIMEOUT = 300.0  # [s] the first unit must be published by then
POLL = 0.1  # [s]


def _start(config: pathlib.Path, log: pathlib.Path) -> subprocess.Popen:
  """The study in a session of its own (so one killpg takes its workers too), writing to log:
  a pipe nobody reads while the test polls could fill and stall the study."""
  env = dict(os.environ, PYTHONPATH=child_pythonpath())
  with open(log, "wb") as out:
    return subprocess.Popen(
      [sys.executable, "-m", "mjdefgrasp.cli.study_commands", "study", str(config), "--quiet", "--jobs", "2"],
      cwd=config.parent, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
    )


def _kill(process: subprocess.Popen) -> None:
  try:
    os.killpg(process.pid, signal.SIGKILL)  # the study and its worker processes
  except ProcessLookupError:
    pass
  process.wait()


def _run(config: pathlib.Path) -> str:
  log = config.parent / f"run-{time.monotonic_ns()}.log"
  process = _start(config, log)
  try:
    process.wait(timeout=KILL_TIMEOUT)
  except subprocess.TimeoutExpired:  # a study left running would load the machine for every later test
    _kill(process)
    raise
  output = log.read_text()
  assert process.returncode == 0, output
  return output


@pytest.mark.slow
def test_killed_study_resumes_to_the_uninterrupted_dataset(tmp_path):
  killed_cfg = write_study(tmp_path / "killed", "study")
  root = killed_cfg.parent / "study"
  log = killed_cfg.parent / "killed.log"
  process = _start(killed_cfg, log)
  deadline = time.monotonic() + KILL_TIMEOUT
  try:
    while not list((root / study.MANIFEST_DIR).glob("*.json")):
      assert process.poll() is None, log.read_text()
      assert time.monotonic() < deadline, "no unit finished in time"
      time.sleep(POLL)
  finally:
    _kill(process)  # mid-run
  finished_before = {p.stem for p in (root / study.MANIFEST_DIR).glob("*.json")}
  assert 1 <= len(finished_before) < len(UNITS)

  output = _run(killed_cfg)
  assert f"{len(finished_before)} finished before, {len(UNITS) - len(finished_before)} to run" in output
  entries = {p.stem: json.loads(p.read_text()) for p in (root / study.MANIFEST_DIR).glob("*.json")}
  assert sorted(entries) == sorted(UNITS)
  resumed = dataset(root)
  table = resumed[0]
  # every unit exactly once: one row per (object, E, grasp), and one partition file per unit
  assert len(table) == len(UNITS) and not table.duplicated(["object", "young", "grasp_id"]).any()
  assert len(list((root / study.TABLE_DIR).rglob("*.parquet"))) == len(UNITS)
  assert not list(root.rglob("*.tmp"))
  assert (table.status == "ok").any()  # the short protocol still squeezes and lifts

  # a third run has nothing left to do
  assert "4 finished before, 0 to run" in _run(killed_cfg)

  clean_cfg = write_study(tmp_path / "clean", "study")
  _run(clean_cfg)
  assert_same_dataset(resumed, dataset(clean_cfg.parent / "study"))
