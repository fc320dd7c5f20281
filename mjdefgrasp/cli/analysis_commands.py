"""``mjdefgrasp analyze`` and ``mjdefgrasp report`` (registered by cli/main.py)."""

from __future__ import annotations

import argparse
import pathlib

from mjdefgrasp.errors import InputError

_DEFAULT_SUBDIR = "analysis"  # analysis folder inside the first results directory


def _add_common(parser: argparse.ArgumentParser) -> None:
  parser.add_argument("results", nargs="+", help="results directories written by `mjdefgrasp eval`")
  parser.add_argument("--trees", type=int, default=100, help="trees per random forest (default 100)")
  parser.add_argument("--seeds", type=int, default=5, help="forests per metric, pooled for the standard error (default 5)")
  parser.add_argument("--seed", type=int, default=0, help="first random seed (default 0)")
  parser.add_argument("--fraction", type=float, default=0.3, help="top / bottom fraction labelled (default 0.3)")
  parser.add_argument("--per-modulus", action="store_true", help="one classifier per (object, E) instead of pooling moduli")
  parser.add_argument("--no-renders", action="store_true", help="skip the MuJoCo renders (no OpenGL needed)")


def add_analyze_arguments(parser: argparse.ArgumentParser) -> None:
  _add_common(parser)
  parser.add_argument("-o", "--output", default=None, help=f"output folder (default RESULTS/{_DEFAULT_SUBDIR})")


def add_report_arguments(parser: argparse.ArgumentParser) -> None:
  _add_common(parser)
  parser.add_argument("-o", "--output", required=True, help="HTML file to write")
  parser.add_argument("--analysis-dir", default=None, help=f"analysis folder to use or fill (default RESULTS/{_DEFAULT_SUBDIR})")
  parser.add_argument("--reanalyze", action="store_true", help="rerun the analysis even if the folder has one of the same results tables and settings")


def _config(args):
  from mjdefgrasp.analysis.importance import GroupBy, ImportanceConfig
  from mjdefgrasp.analysis.pipeline import AnalyzeConfig

  return AnalyzeConfig(
    importance=ImportanceConfig(num_trees=args.trees, num_seeds=args.seeds, seed=args.seed, fraction=args.fraction),
    group_by=GroupBy.OBJECT_MODULUS if args.per_modulus else GroupBy.OBJECT,
    renders=not args.no_renders,
  )


def _analyze(args, out_dir: pathlib.Path) -> dict:
  from mjdefgrasp.analysis.pipeline import analyze

  manifest = analyze(args.results, out_dir, _config(args))
  for notice in manifest["notices"]:
    print(f"notice: {notice}")
  print(
    f"wrote {out_dir}: {len(manifest['plots'])} plots, {len(manifest['renders'])} renders"
    f"{', 1 animation' if manifest['animation'] else ''} in {manifest['timings']['total_s']:.1f} s"
  )
  return manifest


def run_analyze(args) -> int:
  out_dir = pathlib.Path(args.output) if args.output else pathlib.Path(args.results[0]) / _DEFAULT_SUBDIR
  _analyze(args, out_dir)
  return 0


def run_report(args) -> int:
  from mjdefgrasp.analysis.pipeline import is_current
  from mjdefgrasp.analysis.report import write_report
  from mjdefgrasp.analysis.results import check_distinct

  output = pathlib.Path(args.output)
  if output.suffix.lower() not in (".html", ".htm"):
    raise InputError(f"{output}: the report file must end in .html")
  check_distinct(args.results)  # here too: a current analysis is reported without loading the results again
  out_dir = pathlib.Path(args.analysis_dir) if args.analysis_dir else pathlib.Path(args.results[0]) / _DEFAULT_SUBDIR
  # an analysis of other results (or of these before a resumed eval added rows), or with other
  # settings, is redone rather than reported
  if args.reanalyze or not is_current(out_dir, args.results, _config(args)):
    _analyze(args, out_dir)
  write_report(out_dir, output, title=f"mjdefgrasp report: {', '.join(args.results)}")
  print(f"wrote {output}")
  return 0
