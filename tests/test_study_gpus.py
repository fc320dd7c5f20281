"""A local Warp study uses every GPU of the host: one worker process per GPU, each pinned to its card.

The machines CI runs on have no GPU, so the pinning is checked on its own: the pool options
`_run_local` uses give each spawned worker its own CUDA_VISIBLE_DEVICES.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import pytest

from mjdefgrasp.dataset import study
from mjdefgrasp.errors import InputError

from _study_small import pinned_device, write_study


@pytest.fixture
def warp_config(tmp_path):
  return dataclasses.replace(study.load_config(write_study(tmp_path, "study")), backend=study.Backend.WARP)


def test_one_worker_per_visible_gpu(warp_config, monkeypatch):
  monkeypatch.setattr(study, "cuda_device_count", lambda: 4)
  assert study.gpu_workers(warp_config, pending=10) == 4
  assert study.gpu_workers(warp_config, pending=3) == 3  # never more workers than units
  assert study.gpu_workers(dataclasses.replace(warp_config, gpus=2), pending=10) == 2
  with pytest.raises(InputError, match="4 CUDA device"):
    study.gpu_workers(dataclasses.replace(warp_config, gpus=8), pending=10)
  monkeypatch.setattr(study, "cuda_device_count", lambda: 0)
  assert study.gpu_workers(warp_config, pending=10) == 1  # no GPU: one worker (Warp's CPU device)


def test_gpus_setting_is_read_and_validated(tmp_path):
  path = write_study(tmp_path, "study")
  path.write_text("gpus = 2\n" + path.read_text())  # a top-level key: before the first table
  assert study.load_config(path).gpus == 2
  with pytest.raises(InputError, match="gpus"):
    dataclasses.replace(study.load_config(path), gpus=0)


@pytest.mark.parametrize("visible", [None, "3,5"])
def test_each_worker_is_pinned_to_its_own_gpu(monkeypatch, visible):
  if visible is None:
    monkeypatch.delenv("CUDA_VISIBLE_DEVICES", raising=False)
  else:
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", visible)
  context = multiprocessing.get_context("spawn")
  barrier = context.Manager().Barrier(2)  # both tasks run at once: on two distinct workers
  with ProcessPoolExecutor(max_workers=2, mp_context=context, **study.gpu_pool_options(2)) as pool:
    seen = dict(pool.map(pinned_device, [barrier, barrier]))
  assert len(seen) == 2
  assert sorted(seen.values()) == (["0", "1"] if visible is None else ["3", "5"])
