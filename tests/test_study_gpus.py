"""A local Warp study uses every GPU of the host: units_per_gpu worker processes per GPU (default
one), each pinned to its card.

The machines CI runs on have no GPU, so the pinning is checked on its own: the pool options
`_run_local` uses give each spawned worker its own CUDA_VISIBLE_DEVICES.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import pytest

from mjdefgrasp.cli import study_commands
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
  assert study.gpu_workers(dataclasses.replace(warp_config, units_per_gpu=3), pending=10) == 1


def test_several_workers_per_gpu(warp_config, monkeypatch):
  monkeypatch.setattr(study, "cuda_device_count", lambda: 2)
  shared = dataclasses.replace(warp_config, units_per_gpu=3)
  assert study.gpu_workers(shared, pending=10) == 6
  assert study.gpu_workers(shared, pending=4) == 4
  assert study.gpu_workers(dataclasses.replace(shared, gpus=1), pending=10) == 3


def test_gpu_settings_are_read_and_validated(tmp_path):
  path = write_study(tmp_path, "study")
  path.write_text("gpus = 2\nunits_per_gpu = 4\n" + path.read_text())  # top-level keys: before the first table
  config = study.load_config(path)
  assert (config.gpus, config.units_per_gpu) == (2, 4)
  assert study.config_hash(config) == study.config_hash(dataclasses.replace(config, units_per_gpu=1))  # results unchanged
  for setting in ("gpus", "units_per_gpu"):
    with pytest.raises(InputError, match=setting):
      dataclasses.replace(config, **{setting: 0})


def test_bad_units_per_gpu_is_one_line(tmp_path, capsys):
  assert study_commands.main(["study", str(write_study(tmp_path, "study")), "--units-per-gpu", "0", "--dry-run"]) == 2
  err = capsys.readouterr().err.strip()
  assert err == "mjdefgrasp: error: --units-per-gpu must be at least 1, got 0"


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


def test_workers_share_a_gpu_in_turn(monkeypatch):
  # 2 cards, 2 workers each, 3 workers: cards are handed out in turn, never one card thrice
  monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "3,5")
  context = multiprocessing.get_context("spawn")
  barrier = context.Manager().Barrier(3)
  with ProcessPoolExecutor(max_workers=3, mp_context=context, **study.gpu_pool_options(2, per_gpu=2)) as pool:
    seen = dict(pool.map(pinned_device, [barrier] * 3))
  assert len(seen) == 3
  assert sorted(seen.values()) == ["3", "3", "5"]


def test_warp_calls_group_an_objects_moduli(warp_config):
  config = dataclasses.replace(warp_config, moduli=(2e4, 2e5, 2e6))
  every = study.units(config)  # cone and prism × three moduli, object-major
  names = lambda groups: [[u.name for u in g] for g in groups]  # noqa: E731
  assert names(study.calls(dataclasses.replace(config, moduli_per_call=2), every)) == [
    ["prism_E2e4", "prism_E2e5"], ["prism_E2e6"], ["cone_E2e4", "cone_E2e5"], ["cone_E2e6"],
  ]
  # a finished unit leaves its object's others in one call; a call never spans two objects
  pending = [u for u in every if u.name != "prism_E2e5"]
  assert names(study.calls(dataclasses.replace(config, moduli_per_call=None), pending)) == [
    ["prism_E2e4", "prism_E2e6"], ["cone_E2e4", "cone_E2e5", "cone_E2e6"],
  ]
  assert all(len(g) == 1 for g in study.calls(dataclasses.replace(config, backend=study.Backend.MUJOCO, moduli_per_call=None), every))
  assert study.load_config(write_study(warp_config.out.parent / "zero", "study"), overrides=["moduli_per_call=0"]).moduli_per_call is None
  # the default: all of an object's moduli in one call (side by side they gain on the GPU; README)
  assert study.load_config(write_study(warp_config.out.parent / "unset", "study")).moduli_per_call is None
  assert study.load_config(write_study(warp_config.out.parent / "one", "study"), overrides=["moduli_per_call=1"]).moduli_per_call == 1
