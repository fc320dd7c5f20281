"""Compile the CUDA kernels of the GPU session ahead of time, on this machine, for Hopper (sm_90).

MuJoCo Warp builds most kernels lazily, specialised on the model, and the first CUDA run compiles
them all with NVRTC one after another: about 6 minutes of the GPU machine's time (one flex
narrow-phase module alone took 215 s), a fifth of a session's device budget. NVRTC needs no GPU,
so this tool runs the models of `tools/gpu_session.sh` a few steps on Warp's CPU device (which
creates every kernel the same way CUDA would), then compiles each loaded Warp module for sm_90
into `.warpaot/kernels-sm90.tar.xz` (~2 MB: cubins compress well). It travels to the GPU machine
(`carry: [".warpaot"]`), where `gpu_session.sh aot` unpacks it into Warp's kernel cache. The few
CUDA-only kernel variants the CPU path does not create are compiled there on first use;
`gpu_session.sh` prints how many modules came from the cache and how many were compiled. Warp
names each module by a hash of its source, so after a change to any Warp kernel (ours, or a new
MuJoCo Warp) the stale entries are simply not used: re-run this tool before the next GPU session,
or those modules compile there.

  PYTHONPATH=. python tools/warp_aot.py [--out .warpaot] [--arch 90]
"""

from __future__ import annotations

import argparse
import importlib.util
import pathlib
import shutil
import sys
import tarfile
import tempfile
import time

import mujoco

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import warp as wp  # noqa: E402

import mujoco_warp as mjw  # noqa: E402

from mjdefgrasp.backends import warp as warp_backend  # noqa: E402
from mjdefgrasp.backends import warp_dynamic  # noqa: E402
from mjdefgrasp.backends import warp_efm  # noqa: E402
from mjdefgrasp.elasticity import warp_passive  # noqa: E402
from mjdefgrasp.material import Material  # noqa: E402
from mjdefgrasp.mesh.source import load_object  # noqa: E402
from mjdefgrasp.protocol.config import ProtocolConfig  # noqa: E402
from mjdefgrasp.scene.build import SceneConfig, build_scene  # noqa: E402
from mjdefgrasp.tetra.mesher import TetraConfig  # noqa: E402


def _load_tool(name: str):
  spec = importlib.util.spec_from_file_location(name, ROOT / "tools" / f"{name}.py")
  module = importlib.util.module_from_spec(spec)
  sys.modules[name] = module  # a tool's dataclasses look their module up there
  spec.loader.exec_module(module)
  return module


def _exercise_grasp_models(folder: pathlib.Path) -> None:
  """The step, forward and kinematics kernels of every grasp model the GPU session simulates."""
  bench = _load_tool("bench_warp")
  scenes = [bench.box_scene(counts, folder) for counts in bench.OBJECTS.values()]
  # the parity run's prism at 2e5 Pa, built as `evaluate` builds it
  scenes.append(build_scene(load_object("prism", tetra=TetraConfig()), Material(young=2e5), config=SceneConfig()))
  # Newton's kernels are specialised on nv (its Hessian tiles): the 300-node box and the prism,
  # the models the session's Newton stages run; the 2,000-node box's Hessian is too slow on a CPU.
  newton = {id(scenes[0]), id(scenes[-1])}
  for scene in scenes:
    wgm = warp_backend.prepare(scene, ProtocolConfig())
    step = warp_backend.CHECK_EVERY
    for solver in (None, warp_backend.SolverMethod.NEWTON) if id(scene) in newton else (None,):
      bench.bench_warp_steps(wgm, 2, steps=step, warmup=step, device="cpu", solver=solver)
      for test in warp_dynamic.DynamicTest:  # the direction batches' model copies
        cmodel = warp_dynamic._conditions_model(warp_backend.with_solver(wgm.model, solver), wgm.grasp, test)
        m = mjw.put_model(cmodel)
        warp_passive.install_warp_passive(m, cmodel, wgm.grasp.material, flex_name=warp_dynamic.FLEX_NAME)
        d = warp_backend.put_batch(cmodel, wgm.settled, 2, warp_backend.buffer_sizes(cmodel, settled_contacts=wgm.settled_contacts))
        mjw.kinematics(m, d)
        mjw.forward(m, d)
        mjw.step(m, d)


def _exercise_plugin_bench() -> None:
  """The native-StVK and co-rotational cube of `tools/bench_plugin.py`."""
  plugin_bench = _load_tool("bench_plugin")
  material = Material()
  for with_callback in (False, True):
    spec = mujoco.MjSpec.from_string(plugin_bench._xml(material))
    bindings = warp_passive.strip_for_warp(spec)
    m = spec.compile()
    mw = mjw.put_model(m)
    if with_callback:
      warp_passive.install_warp_passive(mw, m, bindings[0].material(), flex_name="object")
    dw = mjw.put_data(m, mujoco.MjData(m), nworld=2, nconmax=200, njmax=1200)
    mjw.step(mw, dw)


def _exercise_copies_bench() -> None:
  """`tools/bench_copies.py`'s models of 2, 3, 4 and 8 copies of the 300-node box: MuJoCo Warp
  specialises a few collision and solver kernels on the model, so each count loads its own."""
  copies = _load_tool("bench_copies")
  with tempfile.TemporaryDirectory() as tmp:
    scene = copies.bench.box_scene(copies.bench.OBJECTS["box300"], pathlib.Path(tmp))
    unit = copies.Unit(scene=scene, wgm=warp_backend.prepare(scene, ProtocolConfig()))
    options = dict(tolerance=1e-4, iterations=100)
    for count in (2, 3, 4, 8):
      units = [unit] * count
      states = copies.unit_states(units, 1, warmup=1, **options)
      copies.CopiesBatch(copies.build_copies(units), states, **options).steps(1)


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--out", type=pathlib.Path, default=ROOT / ".warpaot")
  parser.add_argument("--arch", type=int, default=90, help="CUDA compute capability (90: H100 and H200)")
  args = parser.parse_args()
  wp.config.log_level = wp.LOG_WARNING  # not a line per module loaded: the tool counts them itself
  wp.init()
  started = time.perf_counter()
  with wp.ScopedDevice("cpu"), tempfile.TemporaryDirectory() as tmp:
    _exercise_grasp_models(pathlib.Path(tmp))
    _exercise_plugin_bench()
    _exercise_copies_bench()
  print(f"models exercised on the CPU device in {time.perf_counter() - started:.0f} s")

  cache = pathlib.Path(wp.config.kernel_cache_dir)
  staging = pathlib.Path(tempfile.mkdtemp())
  target = staging / cache.name  # Warp's version folder, as in the kernel cache
  target.mkdir(parents=True)
  for check_skip in (False, True):  # warp_efm's CUDA layout, which a CPU run never creates
    for tiled in (warp_efm.csr_kernel, warp_efm.fused_kernel):
      kernel = tiled(check_skip, warp_efm.LANES, warp_efm.ROWS)
      kernel.module.options["block_dim"] = warp_efm.LANES * warp_efm.ROWS
    warp_efm.diagonal_kernel(check_skip)  # the k_product form without fused_product (a benchmark's)
  modules = [m for m in wp._src.context.user_modules.values() if m.kernels]
  compiled = 0
  for i, module in enumerate(modules, 1):
    try:
      paths = wp.compile_aot_module(module, arch=args.arch, use_ptx=False)
    # a generic kernel without overloads and the like, or a CPU-only tile layout (warp_efm's row
    # to a one-thread block): compiled there if CUDA needs it
    except (RuntimeError, ValueError) as error:
      print(f"  skipped {module.name}: {str(error).splitlines()[0]}")
      continue
    for path in paths:
      folder = target / path.parent.name
      folder.mkdir(exist_ok=True)
      for file in path.parent.iterdir():
        if file.suffix == ".meta" or (file.suffix == ".cubin" and f".sm{args.arch}" in file.name):
          shutil.copy2(file, folder / file.name)
    compiled += 1
    print(f"\r  {i}/{len(modules)} modules compiled for sm_{args.arch} ({time.perf_counter() - started:.0f} s)", end="")
  args.out.mkdir(parents=True, exist_ok=True)
  archive = args.out / f"kernels-sm{args.arch}.tar.xz"
  with tarfile.open(archive, "w:xz") as tar:
    tar.add(target, arcname=cache.name)
  shutil.rmtree(staging)
  print(f"\n{compiled} modules for sm_{args.arch} in {archive} ({archive.stat().st_size / 2**20:.1f} MiB)")


if __name__ == "__main__":
  main()
