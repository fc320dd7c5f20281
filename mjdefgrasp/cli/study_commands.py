"""``mjdefgrasp study`` (resumable multi-object studies) and ``mjdefgrasp import-defgraspsim``."""

from __future__ import annotations

import argparse
import math
import pathlib
import sys

from mjdefgrasp.errors import InputError

DEFAULT_IMPORT_OUT = "defgraspsim-results.parquet"


def add_study_arguments(parser: argparse.ArgumentParser) -> None:
  parser.add_argument("config", nargs="?", default=None, help="study file (.toml); or use --preset")
  parser.add_argument("--preset", default=None, help="a named study instead of a file (paper)")
  parser.add_argument("--out", default=None, help="study root directory (overrides the file's 'out')")
  parser.add_argument(
    "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
    help="override a study setting, TOML value (e.g. grasps=5, protocol.pickup.hold_time=0.2); repeatable",
  )
  parser.add_argument("--dry-run", action="store_true", help="print the units, their state and the estimated cost; run nothing")
  parser.add_argument("--ray", default=None, metavar="ADDRESS", help="run units as Ray tasks: auto, HOST:PORT, or local")
  parser.add_argument("--jobs", type=int, default=None, help="CPU cores of a local mujoco study (default: all; a warp study sets its workers with --gpus and units_per_gpu)")
  parser.add_argument("--gpus", type=int, default=None, help="GPUs of a local warp study (default: all)")
  parser.add_argument(
    "--units-per-gpu", type=int, default=None,
    help="warp units at once on each GPU, one worker process each (default 1; kernels overlap only under NVIDIA MPS)",
  )
  parser.add_argument("--quiet", action="store_true", help="no per-grasp progress bars")


def run_study(args) -> int:
  import dataclasses

  from mjdefgrasp.dataset import study

  config = study.load_config(args.config, preset=args.preset, overrides=args.overrides)
  if args.out is not None:
    config = dataclasses.replace(config, out=pathlib.Path(args.out).resolve())
  if args.jobs is not None:
    if args.jobs < 1:
      raise InputError(f"--jobs must be at least 1, got {args.jobs}")
    config = dataclasses.replace(config, jobs=args.jobs)
  if args.gpus is not None:
    if args.gpus < 1:
      raise InputError(f"--gpus must be at least 1, got {args.gpus}")
    config = dataclasses.replace(config, gpus=args.gpus)
  if args.units_per_gpu is not None:
    if args.units_per_gpu < 1:
      raise InputError(f"--units-per-gpu must be at least 1, got {args.units_per_gpu}")
    config = dataclasses.replace(config, units_per_gpu=args.units_per_gpu)
  report = study.run(config, ray_address=args.ray, dry_run=args.dry_run, progress=not args.quiet)
  if not args.dry_run:
    print(f"{len(report.units)} units: {len(report.skipped)} already finished, {len(report.ran)} run now")
    print(f"wrote {report.root / study.RESULTS_FILE}, {study.TABLE_DIR}/ (Parquet by object and E), {study.EXPORT_DIR}/ (DefGraspSim HDF5)")
  return 0


def add_import_arguments(parser: argparse.ArgumentParser) -> None:
  parser.add_argument("directory", help="DefGraspSim results folder (searched recursively for *_results.h5)")
  parser.add_argument("--out", default=DEFAULT_IMPORT_OUT, help=f"Parquet table to write (default ./{DEFAULT_IMPORT_OUT})")
  parser.add_argument("--friction", type=float, default=float("nan"), help="friction of the reference runs (not in their files)")


def run_import(args) -> int:
  from mjdefgrasp.dataset import defgraspsim, study

  out = pathlib.Path(args.out)
  if out.suffix.lower() != ".parquet":
    raise InputError(f"{out}: the imported table is written as Parquet; name it *.parquet")
  if not (math.isnan(args.friction) or 0 <= args.friction < math.inf):  # NaN: not recorded by the reference
    raise InputError(f"--friction must be a finite number >= 0, got {args.friction}")
  table = defgraspsim.import_results(args.directory, friction=args.friction)
  try:
    out.parent.mkdir(parents=True, exist_ok=True)
    study.atomic_write(out, lambda p: table.to_parquet(p, index=False))
  except OSError as exc:
    raise InputError(f"{out}: cannot write ({exc.strerror or exc})") from None
  units = table.groupby(["object", "young"]).ngroups
  print(f"imported {len(table)} grasps of {units} (object, E) pairs into {out}")
  return 0


def main(argv: list[str] | None = None) -> int:
  """``python -m mjdefgrasp.cli.study_commands study ...``: the same as ``mjdefgrasp study ...``."""
  from mjdefgrasp.cli.main import main as mjdefgrasp_main

  return mjdefgrasp_main(argv)


if __name__ == "__main__":
  sys.exit(main())
