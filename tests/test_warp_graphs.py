"""Captured chunks (warp.ChunkGraphs) change a batch's cost, not its result.

Every batch runs its first chunk uncaptured (it loads the kernels) and every later chunk as a
graph of its length: a CUDA graph on CUDA, Warp's recording of the launches on its CPU device.
The rest of the suite runs the captured path against MuJoCo C; here the same batches, captured and
not, give identical results on Warp's CPU device, and the chunk schedule and graph reuse are
checked on a counter.
"""

from __future__ import annotations

import numpy as np
import pytest

from mjdefgrasp.material import Material
from mjdefgrasp.protocol.dynamic import DynamicTest
from mjdefgrasp.scene.build import build_scene

wp = pytest.importorskip("warp")
pytest.importorskip("mujoco_warp")

from mjdefgrasp.backends import mujoco_c  # noqa: E402
from mjdefgrasp.backends import warp as warp_backend  # noqa: E402
from mjdefgrasp.backends import warp_dynamic  # noqa: E402

from test_backend_warp import CONTINUOUS, CPU_ITERATIONS, POSES, PROTOCOL, box_object  # noqa: E402
from test_backend_warp_dynamic import DYNAMIC, SIZES  # noqa: E402


@wp.kernel
def _tick(counter: wp.array(dtype=int)):
  counter[0] += 1


def test_chunk_schedule_and_graph_reuse_on_a_counter():
  with wp.ScopedDevice("cpu"):
    counter = wp.zeros(1, dtype=int)
    calls = []

    def run_steps(count: int) -> None:
      calls.append(count)
      for _ in range(count):
        wp.launch(_tick, dim=1, inputs=[counter])

    chunks = warp_backend.ChunkGraphs(run_steps, capture=True)
    lengths, done, total = [], 0, 140
    while done < total:
      length = chunks.next_length(chunk_steps=50, steps_left=total - done)
      chunks.launch(length)
      lengths.append(length)
      done += length
      assert counter.numpy()[0] == done  # a captured chunk ran, and only once
    # a short uncaptured first chunk, then full chunks, then the tail: two graphs, each recorded once
    assert lengths == [warp_backend.CHECK_EVERY, 50, 50, 30]
    assert calls == [warp_backend.CHECK_EVERY, 50, 30] and sorted(chunks.graphs) == [30, 50]

    uncaptured = warp_backend.ChunkGraphs(run_steps, capture=False)
    assert uncaptured.next_length(chunk_steps=50) == 50
    uncaptured.launch(50)
    uncaptured.launch(50)
    assert counter.numpy()[0] == total + 100 and not uncaptured.graphs


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
  scene = build_scene(box_object(tmp_path_factory.mktemp("box")), Material(young=2e5))
  return warp_backend.prepare(scene, PROTOCOL)


def _same(a: float, b: float) -> bool:
  return (np.isnan(a) and np.isnan(b)) or a == b


def test_a_captured_pickup_batch_equals_the_uncaptured_one(prepared):
  runs = [
    warp_backend.simulate_pickup_batch(
      prepared, POSES, PROTOCOL, device="cpu", chunk_steps=50, iterations=CPU_ITERATIONS, capture_graph=capture,
    )
    for capture in (False, True)
  ]
  (plain, captured) = runs
  assert [r.status for r in plain.results] == [r.status for r in captured.results]
  assert sum(r.status.value == "ok" for r in captured.results) == 2  # two grasps hold, one misses
  for a, b in zip(plain.results, captured.results):
    for name in CONTINUOUS:
      assert _same(getattr(a, name), getattr(b, name)), name
    assert sorted(a.features) == sorted(b.features)
    for name in a.features:
      assert _same(a.features[name], b.features[name]), name
  # uncaptured chunks of 50 from step 0; captured: 10 first, then 50s
  assert plain.report.steps % 50 == 0 and (captured.report.steps - warp_backend.CHECK_EVERY) % 50 == 0


def test_a_captured_direction_batch_with_a_short_tail_equals_the_uncaptured_one(prepared):
  _, fork, _ = mujoco_c.run_grasp(prepared.grasp, POSES[0], pickup=True, acceleration_fork=True, dynamic=DYNAMIC)
  assert fork is not None
  chunk = 40  # the linear batch's steps are not a multiple of it, so its last chunk is a shorter graph
  runs = [
    warp_dynamic.run_direction_batch(
      prepared, [fork], DynamicTest.LINEAR, PROTOCOL, dynamic=DYNAMIC, device="cpu", directions=[0, 8],
      iterations=CPU_ITERATIONS, sizes=SIZES, chunk_steps=chunk, capture_graph=capture,
    )
    for capture in (False, True)
  ]
  (plain, plain_report), (captured, captured_report) = runs
  assert plain_report.steps == captured_report.steps
  assert (captured_report.steps - warp_backend.CHECK_EVERY) % chunk, "no short tail: pick another chunk length"
  for k in (0, 8):
    a, b = plain[0][k], captured[0][k]
    assert a.failure_reason == b.failure_reason and a.timed_out == b.timed_out
    assert _same(a.failure_acceleration, b.failure_acceleration)
