"""``mjdefgrasp eval``: the grasp battery on one object, one or more moduli."""

from __future__ import annotations

import argparse
import pathlib

from mjdefgrasp.errors import InputError

DEFAULT_GRASPS = 4
DEFAULT_OBJECT = "prism"
QUICK_TESTS = "pickup"
DEFAULT_OUT = "mjdefgrasp-results"


def add_arguments(parser: argparse.ArgumentParser) -> None:
  source = parser.add_mutually_exclusive_group()
  source.add_argument("--grasps", type=int, default=None, help=f"number of antipodal grasps to sample (default {DEFAULT_GRASPS})")
  source.add_argument("--grasp-file", default=None, help="grasp poses (.h5 with dataset 'poses', .npy or .csv; mesh frame)")
  parser.add_argument(
    "--tests",
    default=None,
    help="comma-separated tests: pickup,reorient,linear,angular (default: all four; with no OBJECT, the quick demo runs pickup only)",
  )
  parser.add_argument(
    "--backend", default="mujoco", choices=["mujoco", "warp", "auto"],
    help="mujoco (MuJoCo C, default), warp (MuJoCo Warp: grasps and grasp x direction as worlds of batches) or auto (Warp when CUDA exists; stiff moduli, E >= 1e8 Pa, stay on MuJoCo C)",
  )
  parser.add_argument("--device", default="cuda", choices=["cuda", "cpu"], help="Warp device (default cuda)")
  parser.add_argument(
    "--warp-tolerance", type=_number_or_scene(float), default=None,
    help="constraint-solver tolerance on MuJoCo Warp, or 'scene' (the scene's 1e-6, as on MuJoCo C);"
         " default 1e-4 below E = 1e8 Pa (pickup parity with MuJoCo C checked on the GPU, README), the scene's from there on",
  )
  parser.add_argument(
    "--warp-iterations", type=_number_or_scene(int), default=None,
    help="solver iteration cap on MuJoCo Warp, or 'scene' (the scene's 1,000, as on MuJoCo C);"
         " default 50 below E = 1e8 Pa, the scene's from there on",
  )
  parser.add_argument(
    "--warp-solver", default=None,
    help="constraint solver on MuJoCo Warp, cg or newton (default: the scene's, as on MuJoCo C: cg below E = 1e8 Pa, newton from there on)",
  )
  parser.add_argument(
    "--warp-separate-moduli", action="store_true",
    help="on MuJoCo Warp, one battery per modulus (default: the soft moduli's grasps share each batch, scaled to their moduli)",
  )
  parser.add_argument(
    "--timestep", type=float, default=None,
    help="simulation step [s] on either backend, the contacts kept as stiff and the hand gains following it"
         " (default 0.001; README: Simulation settings has what 0.002 changes)",
  )
  parser.add_argument("--out", default=DEFAULT_OUT, help=f"output directory (default ./{DEFAULT_OUT})")
  parser.add_argument("--seed", type=int, default=0, help="grasp-sampler seed (default 0)")
  parser.add_argument("--jobs", type=int, default=None, help="worker processes (default: all CPU cores)")
  parser.add_argument("--protocol", default="paper", choices=["paper", "reference"], help="paper values or the reference code's")
  parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _number_or_scene(kind: type):
  """An argparse type: a `kind` value, else the text as given ('scene' is api.SCENE, the scene's
  setting), which api.check_warp_options refuses in one line if it is neither."""

  def parse(text: str):
    try:
      return kind(text)
    except ValueError:
      return text

  return parse


def _moduli(text: str | None) -> tuple[float, ...]:
  if text is None:
    return (2e5,)
  try:
    values = tuple(float(v) for v in text.split(",") if v.strip())
  except ValueError:
    raise InputError(f"--young must be comma-separated numbers in Pa, got {text!r}") from None
  if not values:
    raise InputError("--young is empty")
  return values


def run(args) -> int:
  from mjdefgrasp.api import ALL_TESTS, evaluate
  from mjdefgrasp.cli.main import _material_from_args
  from mjdefgrasp.protocol import presets
  from mjdefgrasp.scene.build import SceneConfig

  moduli = _moduli(args.young)
  material = _material_from_args(args, moduli[0])
  if args.jobs is not None and args.jobs < 1:
    raise InputError(f"--jobs must be at least 1, got {args.jobs}")
  grasps = args.grasp_file if args.grasp_file else (args.grasps if args.grasps is not None else DEFAULT_GRASPS)
  # `mjdefgrasp eval` alone is the quick demo (pickup of a few grasps on the default prism);
  # naming an object runs the whole battery unless --tests says otherwise.
  if args.tests is not None:
    tests = args.tests  # as given: an empty --tests "" is an error, not the default
  else:
    tests = QUICK_TESTS if args.object is None else ",".join(t.value for t in ALL_TESTS)
  obj = args.object or DEFAULT_OBJECT
  protocol, dynamic = presets.battery(args.protocol)
  scene_config = SceneConfig().with_timestep(args.timestep)
  table = evaluate(
    obj,
    young=moduli,
    material=material,
    grasps=grasps,
    tests=tests,
    out=args.out,
    seed=args.seed,
    jobs=args.jobs,
    scale=args.scale,
    element_size=args.element_size,
    protocol=protocol,
    dynamic=dynamic,
    scene_config=scene_config,
    backend=args.backend,
    device=args.device,
    warp_tolerance=args.warp_tolerance,
    warp_iterations=args.warp_iterations,
    warp_solver=args.warp_solver,
    warp_shared_moduli=not args.warp_separate_moduli,
    progress=not args.quiet,
  )
  print(summary(table))
  print(f"\nwrote {pathlib.Path(args.out) / 'results.parquet'}, arrays/, run.json")
  return 0


def summary(table) -> str:
  import pandas as pd

  columns = ["young", "grasp_id", "status", "pickup_success", "stress_max", "deformation_max", "strain_energy",
             "linear_instability", "angular_instability", "deformation_controllability", "gripper_sep", "num_contacts"]
  with pd.option_context("display.width", 160, "display.max_columns", 20, "display.float_format", "{:.4g}".format):
    return table[columns].to_string(index=False)
