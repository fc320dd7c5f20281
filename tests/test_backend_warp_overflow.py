"""Warp backend buffers: an overflow is detected and the batch re-run larger, never ignored."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("warp")
pytest.importorskip("mujoco_warp")

from mujoco_warp._src.types import OverflowType  # noqa: E402

from mjdefgrasp.backends import mujoco_c  # noqa: E402
from mjdefgrasp.backends import warp as warp_backend  # noqa: E402
from mjdefgrasp.dataset.schema import GraspStatus  # noqa: E402
from mjdefgrasp.material import Material  # noqa: E402
from mjdefgrasp.scene.build import build_scene  # noqa: E402

from test_backend_warp import CPU_ITERATIONS, FEATURES, POSES, PROTOCOL, box_object  # noqa: E402

CONTACT_OVERFLOWS = OverflowType.BROADPHASE | OverflowType.NARROWPHASE | OverflowType.CCD


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
  scene = build_scene(box_object(tmp_path_factory.mktemp("box")), Material(young=2e5))
  return warp_backend.prepare(scene, PROTOCOL)


def test_overflow_during_the_run_is_detected_and_the_batch_rerun(prepared):
  # room for the settled contacts only: the seed fits, the first finger contacts overflow
  n = prepared.settled_contacts
  tight = warp_backend.BufferSizes(nconmax=n, nccdmax=n, njmax=1000)
  outcome = warp_backend.simulate_pickup_batch(
    prepared, POSES[:1], PROTOCOL, device="cpu", chunk_steps=50, iterations=CPU_ITERATIONS, sizes=tight
  )
  assert outcome.report.reruns, "no overflow detected"
  bits, before = outcome.report.reruns[0]
  assert before == tight and bits & CONTACT_OVERFLOWS
  assert outcome.report.sizes.nconmax > tight.nconmax
  assert outcome.report.sizes.nccdmax > tight.nccdmax
  # the re-run is a complete, valid grasp: the same outcome as MuJoCo C
  c = mujoco_c.run_pickup(prepared.grasp, POSES[0])
  w = outcome.results[0]
  assert w.status is c.status is GraspStatus.OK
  assert w.pickup_success == c.pickup_success == 1.0
  relative = [abs(w.features[k] - c.features[k]) / max(abs(c.features[k]), 1e-12) for k in FEATURES]
  assert np.median(relative) < 0.1, relative


def test_seed_beyond_the_buffers_grows_them_before_running(prepared):
  sizes = warp_backend.BufferSizes(nconmax=4, nccdmax=4, njmax=16)
  for _ in range(warp_backend.MAX_RERUNS):
    bits = warp_backend._seed_overflow(prepared.settled, sizes)
    if not bits:
      break
    sizes = sizes.grown(bits, current_nnz=0)
  assert sizes.nconmax >= prepared.settled.ncon and sizes.njmax >= prepared.settled.nefc


def test_derived_sizes_cover_the_settled_state(prepared):
  sizes = warp_backend.buffer_sizes(prepared.model, settled_contacts=prepared.settled_contacts)
  assert not warp_backend._seed_overflow(prepared.settled, sizes)
  assert sizes.nccdmax <= sizes.nconmax
