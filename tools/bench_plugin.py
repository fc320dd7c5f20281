"""Cost of the co-rotational plugin as a ratio of native-StVK step time.

Scene: an 8³-vertex (2,058-tet) cube flexcomp squeezed lightly on a floor, discrete integrator,
CG, 1 ms. Prints MuJoCo C steps/s with the plugin and with native StVK alone, the plugin's own
time per step inside mj_step (its compute() timer), compute() calls per step, CG iterations per
step of both models (a different trajectory can cost solver iterations), and the same ratio for
MuJoCo Warp on CUDA (Warp callback vs none) when a GPU is present; `--json PATH` writes them.

The plugin's cost must be measured on the deformed trajectory: at qpos0 (F = I) the polar
decomposition is trivial and an isolated mj_passive call there understates the cost.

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

from mjdefgrasp.elasticity import _plugin  # noqa: E402
from mjdefgrasp.material import Material  # noqa: E402

COUNT = 8  # vertices per side: 7³ cells × 6 = 2,058 tets
SPACING = 0.04 / (COUNT - 1)  # 4 cm cube [m]
SETTLE_STEPS = 50  # steps onto the floor before timing


def _xml(material: Material) -> str:
  half = 0.02
  return grid_xml(material, count=COUNT, spacing=SPACING, pos=(0, 0, half + 0.0006),
                  bodies='<geom type="plane" size="0.2 0.2 0.01" friction="0.7"/>')


def _time_c(model: str, steps: int, young: float) -> dict:
  mat = Material(model=model, young=young)
  m = compile_model(_xml(mat), mat)
  d = mujoco.MjData(m)
  for _ in range(SETTLE_STEPS):
    mujoco.mj_step(m, d)
  before = _plugin.stats(d) if m.nplugin else None
  iterations = 0
  t0 = time.perf_counter()
  for _ in range(steps):
    mujoco.mj_step(m, d)
    iterations += int(d.solver_niter[0])
  dt = time.perf_counter() - t0
  assert np.isfinite(d.qpos).all()
  out = {"steps_per_s": steps / dt, "elements": int(m.nflexelem), "cg_iterations_per_step": iterations / steps}
  if before is not None:
    after = _plugin.stats(d)
    out["plugin_calls_per_step"] = (after.calls - before.calls) / steps
    out["plugin_us_per_step"] = 1e6 * (after.seconds - before.seconds) / steps
    evaluations = after.evaluations - before.evaluations
    out["newton_iterations_per_element"] = (after.newton_iterations - before.newton_iterations) / evaluations
    out["fallback_fraction"] = (after.fallbacks - before.fallbacks) / evaluations
  return out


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
    stvk.append(_time_c("stvk", args.steps, args.young))
    corot.append(_time_c("corotational", args.steps, args.young))
  best_stvk = max(stvk, key=lambda r: r["steps_per_s"])
  best_corot = max(corot, key=lambda r: r["steps_per_s"])
  result = {
      "machine": platform.node(),
      "elements": best_stvk["elements"],
      "c_steps_per_s_stvk": best_stvk["steps_per_s"],
      "c_steps_per_s_corotational": best_corot["steps_per_s"],
      "c_ratio_step_time": best_stvk["steps_per_s"] / best_corot["steps_per_s"],
      "c_plugin_us_per_step": min(r["plugin_us_per_step"] for r in corot),
      "c_plugin_calls_per_step": best_corot["plugin_calls_per_step"],
      "c_cg_iterations_per_step_stvk": best_stvk["cg_iterations_per_step"],
      "c_cg_iterations_per_step_corotational": best_corot["cg_iterations_per_step"],
      "c_newton_iterations_per_element": best_corot["newton_iterations_per_element"],
      "c_fallback_fraction": best_corot["fallback_fraction"],
  }
  step_us_stvk = 1e6 / result["c_steps_per_s_stvk"]
  print(f"MuJoCo C, {result['elements']} tets, CPU: StVK {result['c_steps_per_s_stvk']:.1f} steps/s,"
        f" co-rotational {result['c_steps_per_s_corotational']:.1f} steps/s,"
        f" step-time ratio {result['c_ratio_step_time']:.3f} (goal <= 1.15)")
  print(f"  plugin {result['c_plugin_us_per_step']:.0f} us per step inside mj_step"
        f" ({result['c_plugin_us_per_step'] / step_us_stvk:.1%} of a StVK step),"
        f" {result['c_plugin_calls_per_step']:.2f} compute() calls per step,"
        f" {result['c_newton_iterations_per_element']:.2f} Newton steps per element,"
        f" exact fallback for {result['c_fallback_fraction']:.2%} of elements;"
        f" CG iterations per step StVK {result['c_cg_iterations_per_step_stvk']:.2f},"
        f" co-rotational {result['c_cg_iterations_per_step_corotational']:.2f}")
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
