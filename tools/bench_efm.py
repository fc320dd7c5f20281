"""The flex-stiffness product of the effective metric: MuJoCo Warp's kernels against backends.warp_efm.

For the 312-node box of tools/bench_warp.py with the hand, fingers pressed on it, at each --nworld:
times `--launches` products in one CUDA graph, in rotated orders (medians kept), and prints each
one's time per product, the bytes of K it reads per second, and its largest difference from
MuJoCo Warp's result. Two products:

* (diagonal + K) · v: MuJoCo Warp's `_eff_mul_diag_and_csr` (one thread a row) against warp_efm's
  tiled K kernel at each --layout LANESxROWS (threads a row × rows a block; its diagonal term in a
  launch of its own, as the k_product form runs it);
* (M + diagonal + K) · v: MuJoCo Warp's `mul_m_kernel` and `_eff_mul_diag_and_csr`, two launches,
  against warp_efm's one-launch `fused_kernel` at each layout (the fused_product form).

  python tools/bench_efm.py [--nworld 150 1040] [--layout 8x16 32x8 4x32] [--json PATH]
  python tools/bench_efm.py --device cpu --nworld 2 --launches 2 --repeats 1   # a smoke run
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import sys
import tempfile
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tools")]

import bench_warp as bench  # noqa: E402
import warp as wp  # noqa: E402
from mujoco_warp._src import support  # noqa: E402

from mjdefgrasp.backends import warp as warp_backend  # noqa: E402
from mjdefgrasp.backends import warp_efm  # noqa: E402
from mjdefgrasp.protocol.config import ProtocolConfig  # noqa: E402
from mjdefgrasp.scene.build import SceneConfig  # noqa: E402


def layout_arg(text: str) -> tuple[int, int]:
  lanes, _, rows = text.partition("x")
  try:
    pair = int(lanes), int(rows)
  except ValueError:
    raise argparse.ArgumentTypeError(f"{text!r}: LANESxROWS, e.g. 8x16") from None
  if pair[0] < 1 or pair[1] < 1 or (pair[0] * pair[1]) % 32 or pair[0] * pair[1] > 1024:
    raise argparse.ArgumentTypeError(f"{text!r}: LANES × ROWS must be a multiple of 32 up to 1,024")
  return pair


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--device", default="cuda", choices=["cuda", "cpu"])
  parser.add_argument("--nworld", type=int, nargs="+", default=[150, 1040])
  parser.add_argument("--layout", type=layout_arg, nargs="+", default=[(8, 16), (32, 8), (4, 32), (16, 16)])
  parser.add_argument("--launches", type=int, default=200, help="products per timed graph")
  parser.add_argument("--repeats", type=int, default=5)
  parser.add_argument("--json", type=pathlib.Path)
  args = parser.parse_args()
  rows = []
  with tempfile.TemporaryDirectory() as tmp, wp.ScopedDevice(args.device):
    wgm = warp_backend.prepare(bench.box_scene(bench.OBJECTS["box300"], pathlib.Path(tmp), config=SceneConfig()), ProtocolConfig())
    sizes = warp_backend.buffer_sizes(wgm.model, settled_contacts=wgm.settled_contacts)
    for nworld in args.nworld:
      batch = bench.in_contact_batch(wgm, bench.grasp_poses(nworld, np.random.default_rng(0)), sizes, warmup=10,
                                     tolerance=1e-4, iterations=50)
      m, d = batch.m, batch.d
      rng = np.random.default_rng(1)
      vec = wp.array(rng.standard_normal((nworld, m.nv)).astype(np.float32))
      skip = wp.zeros(nworld, dtype=bool)
      out = {}

      def original(res):
        # MuJoCo Warp's own kernel: warp_efm.install (which put_warp_model ran) has put its
        # diagonal-only kernel under the module's name
        wp.launch(warp_efm.MUJOCO_WARP["_eff_mul_diag_and_csr"](True), dim=(nworld, m.nv),
                  inputs=[m.efm_K_rownnz, m.efm_K_rowadr, m.efm_K_colind, d.efm_diag, d.efm_K_val, vec, skip], outputs=[res])

      def tiled(lanes, rows_):
        def run(res):
          wp.launch(warp_efm.diagonal_kernel(True), dim=(nworld, m.nv),
                    inputs=[m.efm_K_rownnz, m.efm_K_rowadr, m.efm_K_colind, d.efm_diag, d.efm_K_val, vec, skip], outputs=[res])
          warp_efm.csr_launch(m.nv, m.efm_K_rownnz, m.efm_K_rowadr, m.efm_K_colind, d.efm_K_val, vec, skip, res,
                              check_skip=True, lanes=lanes, rows=rows_)
        return run

      def original_full(res):
        wp.launch(support.mul_m_kernel(True), dim=(nworld, m.nv),
                  inputs=[m.M_mulm_rowadr, m.M_mulm_col, m.M_mulm_madr, d.M, vec, skip], outputs=[res])
        original(res)

      def fused(lanes, rows_):
        def run(res):
          wp.launch_tiled(warp_efm.fused_kernel(True, lanes, rows_), dim=(nworld, (m.nv + rows_ - 1) // rows_),
                          inputs=[m.nv, m.M_mulm_rowadr, m.M_mulm_col, m.M_mulm_madr, m.efm_K_rownnz, m.efm_K_rowadr,
                                  m.efm_K_colind, d.M, d.efm_diag, d.efm_K_val, vec, skip],
                          outputs=[res], block_dim=lanes * rows_)
        return run

      cpu = args.device == "cpu"  # a CPU tile block is one thread wide
      layouts = [(1, 1)] if cpu else args.layout
      forms = ({"mujoco_warp": original} | {f"tiled {a}x{b}": tiled(a, b) for a, b in args.layout}
               | {"mujoco_warp M+K": original_full} | {f"fused {a}x{b}": fused(a, b) for a, b in layouts})
      graphs = {}
      for name, form in forms.items():
        res = wp.zeros((nworld, m.nv), dtype=float)
        form(res)  # loads the kernels before any capture
        wp.synchronize()
        out[name] = res.numpy()
        if args.device == "cuda":
          scratch = wp.zeros((nworld, m.nv), dtype=float)
          with wp.ScopedCapture() as capture:
            for _ in range(args.launches):
              form(scratch)
          graphs[name] = capture.graph
      def reference_of(name):
        return "mujoco_warp M+K" if name.startswith(("fused", "mujoco_warp M+K")) else "mujoco_warp"
      samples = {name: [] for name in forms}
      names = list(forms)
      if args.device == "cuda":
        for r in range(args.repeats):
          for k in range(len(names)):
            name = names[(k + r) % len(names)]
            wp.synchronize()
            started = time.perf_counter()
            wp.capture_launch(graphs[name])
            wp.synchronize()
            samples[name].append(1e6 * (time.perf_counter() - started) / args.launches)
      k_bytes = nworld * m.nefmK * 4
      print(f"box300, {nworld} worlds on {args.device} (CPU: one thread a row): nv {m.nv}, K entries {m.nefmK} a world ({m.nefmK / m.nv:.1f} a row)")
      for name in names:
        reference = out[reference_of(name)]
        diff = float(np.abs(out[name] - reference).max() / np.abs(reference).max())
        if samples[name]:
          us = statistics.median(samples[name])
          base = statistics.median(samples[reference_of(name)])
          print(f"  {name:16s} {us:9.1f} us a product ({k_bytes / us / 1e3:7.1f} GB/s of K values),"
                f" {base / us:5.2f} x {reference_of(name)}'s; largest difference {diff:.1e} of the largest entry")
        else:
          print(f"  {name:16s} largest difference {diff:.1e} of the largest entry")
        rows.append(dict(nworld=nworld, form=name, us_per_product=statistics.median(samples[name]) if samples[name] else None,
                         samples=samples[name], max_rel_difference=diff))
      del batch, graphs
  if args.device == "cuda":
    print(f"card: {wp.get_device('cuda').name}")
  if args.json:
    args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
  main()
