"""The same small study through a local Ray cluster gives the local run's dataset."""

from __future__ import annotations

import dataclasses
import os

import pytest

from mjdefgrasp.dataset import study

from _study_small import UNITS, assert_same_dataset, child_pythonpath, dataset, write_study

ray = pytest.importorskip("ray", reason="Ray is the optional extra mjdefgrasp[ray]; not installed")
RAY_CPUS = 2


@pytest.fixture
def ray_cluster():
  env = {"PYTHONPATH": child_pythonpath()}
  if "MJDEFGRASP_CACHE" in os.environ:
    env["MJDEFGRASP_CACHE"] = os.environ["MJDEFGRASP_CACHE"]
  # address="local": a cluster of its own even where RAY_ADDRESS or a running `ray start` exists
  ray.init(address="local", num_cpus=RAY_CPUS, include_dashboard=False, runtime_env={"env_vars": env}, log_to_driver=False)
  yield
  ray.shutdown()


@pytest.mark.slow
def test_ray_run_gives_the_local_dataset(tmp_path, ray_cluster):
  config = study.load_config(write_study(tmp_path / "ray", "study"))
  report = study.run(config, ray_address="auto", progress=False)
  assert sorted(report.ran) == sorted(UNITS)
  on_ray = dataset(config.out)

  local = study.load_config(write_study(tmp_path / "local", "study"))
  study.run(dataclasses.replace(local, jobs=RAY_CPUS), progress=False)
  assert_same_dataset(on_ray, dataset(local.out))
