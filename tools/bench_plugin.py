"""Cost of the co-rotational plugin as a ratio of native-StVK step time.

Scene: an 8³-vertex (2,058-tet) cube flexcomp squeezed lightly on a floor, discrete integrator,
CG, 1 ms. Prints MuJoCo C steps/s with the plugin and with native StVK alone, and the same for
MuJoCo Warp on CUDA (Warp callback vs none) when a GPU is present; `--json PATH` writes them.

  PYTHONPATH=. python tools/bench_plugin.py [--steps 300] [--nworld 1024] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from _elasticity_scenes import compile_model, grid_xml  # noqa: E402

from mjdefgrasp.material import Material  # noqa: E402

COUNT = 8  # vertices per side: 7³ cells × 6 = 2,058 tets
SPACING = 0.04 / (COUNT - 1)  # 4 cm cube [m]


def _xml(material: Material) -> str:
  half = 0.02
  return grid_xml(material, count=COUNT, spacing=SPACING, pos=(0, 0, half + 0.0006),
                  bodies='<geom type="plane" size="0.2 0.2 0.01" friction="0.7"/>')


def _time_c(model: str, steps: int, young: float) -> tuple[float, int]:
  mat = Material(model=model, young=young)
  m = compile_model(_xml(mat), mat)
  d = mujoco.MjData(m)
  for _ in range(50):  # settle onto the floor
    mujoco.mj_step(m, d)
  t0 = time.perf_counter()
  for _ in range(steps):
    mujoco.mj_step(m, d)
  dt = time.perf_counter() - t0
  assert np.isfinite(d.qpos).all()
  return steps / dt, m.nflexelem


def _time_c_passive(model: str, reps: int, young: float) -> float:
  """Seconds per mj_fwdPosition+passive evaluation (isolates the plugin's own cost)."""
  mat = Material(model=model, young=young)
  m = compile_model(_xml(mat), mat)
  d = mujoco.MjData(m)
  mujoco.mj_forward(m, d)
  t0 = time.perf_counter()
  for _ in range(reps):
    mujoco.mj_passive(m, d)
  return (time.perf_counter() - t0) / reps


def _time_warp(steps: int, nworld: int, young: float) -> dict:
  import warp as wp
  import mujoco_warp as mjw

  from mjdefgrasp.elasticity import warp_passive

  if not wp.is_cuda_available():
    return {"skipped": "no CUDA device"}
  wp.set_device("cuda:0")
  out = {}
  mat = Material(young=young)
  for label, with_callback in (("native_stvk", False), ("corotational", True)):
    spec = mujoco.MjSpec.from_string(_xml(mat))
    bindings = warp_passive.strip_for_warp(spec)
    m = spec.compile()
    mw = mjw.put_model(m)
    if with_callback:
      warp_passive.install_warp_passive(mw, m, bindings[0].material(), flex_name="object")
    d = mujoco.MjData(m)
    dw = mjw.put_data(m, d, nworld=nworld, nconmax=200, njmax=1200)
    mjw.step(mw, dw)  # compile
    with wp.ScopedCapture() as capture:
      mjw.step(mw, dw)
    for _ in range(10):
      wp.capture_launch(capture.graph)
    wp.synchronize()
    t0 = time.perf_counter()
    for _ in range(steps):
      wp.capture_launch(capture.graph)
    wp.synchronize()
    out[label] = nworld * steps / (time.perf_counter() - t0)
    out[f"{label}_finite"] = bool(np.isfinite(dw.qpos.numpy()).all())
  out["ratio_step_time"] = out["native_stvk"] / out["corotational"]
  out["nworld"] = nworld
  return out


def main() -> int:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--steps", type=int, default=300)
  parser.add_argument("--young", type=float, default=2e5)
  parser.add_argument("--nworld", type=int, default=1024)
  parser.add_argument("--repeats", type=int, default=3, help="alternating C runs; the best of each is kept")
  parser.add_argument("--json", type=Path)
  args = parser.parse_args()

  stvk, corot = [], []
  for _ in range(args.repeats):
    s, nelem = _time_c("stvk", args.steps, args.young)
    c, _ = _time_c("corotational", args.steps, args.young)
    stvk.append(s)
    corot.append(c)
  passive_stvk = _time_c_passive("stvk", 200, args.young)
  passive_corot = _time_c_passive("corotational", 200, args.young)
  result = {
      "machine": platform.node(),
      "elements": int(nelem),
      "c_steps_per_s_stvk": max(stvk),
      "c_steps_per_s_corotational": max(corot),
      "c_ratio_step_time": max(stvk) / max(corot),
      "c_plugin_us_per_eval": 1e6 * (passive_corot - passive_stvk),
  }
  print(f"MuJoCo C, {nelem} tets, CPU: StVK {max(stvk):.1f} steps/s, co-rotational {max(corot):.1f} steps/s,"
        f" step-time ratio {result['c_ratio_step_time']:.3f} (goal <= 1.15);"
        f" plugin {result['c_plugin_us_per_eval']:.0f} us per passive evaluation")
  try:
    warp = _time_warp(args.steps, args.nworld, args.young)
  except ImportError as error:
    warp = {"skipped": f"mujoco_warp unavailable: {error}"}
  result["warp"] = warp
  if "skipped" in warp:
    print(f"MuJoCo Warp on CUDA: skipped ({warp['skipped']})")
  else:
    print(f"MuJoCo Warp on CUDA, {warp['nworld']} worlds: StVK {warp['native_stvk']:.0f} world-steps/s,"
          f" co-rotational {warp['corotational']:.0f} world-steps/s, step-time ratio"
          f" {warp['ratio_step_time']:.3f} (goal <= 1.10)")
  if args.json:
    args.json.write_text(json.dumps(result, indent=2))
  return 0


if __name__ == "__main__":
  sys.exit(main())
