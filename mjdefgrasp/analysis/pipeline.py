"""``mjdefgrasp analyze``: importance table, summary, plots and renders of results directories.

Writes into the output folder:
  importance.parquet / .csv   the classifier table (importance.IMPORTANCE_COLUMNS)
  summary.parquet / .csv      per (object, E): grasp counts by status, success rate, metric medians
  plots/*.png, *.svg          the figures (plots.py)
  renders/*.png, *.gif        stress renders and one grasp's animation (grasp_renders.py)
  analysis.json               manifest of the above, with captions and notices (read by `report`)
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import pathlib
import time
from typing import Sequence

import numpy as np
import pandas as pd

from mjdefgrasp.analysis import importance as importance_mod
from mjdefgrasp.analysis import plots
from mjdefgrasp.analysis.results import CONTINUOUS_METRICS, TABLE_FILE, load_results
from mjdefgrasp.dataset import schema
from mjdefgrasp.errors import InputError

MANIFEST = "analysis.json"


@dataclasses.dataclass(frozen=True, kw_only=True)
class AnalyzeConfig:
  """importance: classifier settings; group_by: rows per classifier; plots: figure settings;
  renders: also render grasps (needs an OpenGL backend); render: render settings (None: defaults)."""

  importance: importance_mod.ImportanceConfig = importance_mod.ImportanceConfig()
  group_by: importance_mod.GroupBy = importance_mod.GroupBy.OBJECT
  plots: plots.PlotConfig = plots.PlotConfig()
  renders: bool = True
  render: object | None = None  # grasp_renders.GraspRenderConfig; imported lazily (GL set-up)


def summary_table(table: pd.DataFrame) -> pd.DataFrame:
  """Per (object, E): number of grasps, of each status, pickup success rate and metric medians."""
  rows = []
  for (object_name, young), group in table.groupby(["object", "young"], sort=True):
    row = {"object": object_name, "young": young, "grasps": len(group)}
    for status in schema.GraspStatus:
      row[f"n_{status.value}"] = int((group["status"] == status.value).sum())
    success = group["pickup_success"].dropna()
    row["pickup_success_rate"] = float(success.mean()) if len(success) else np.nan
    for metric in CONTINUOUS_METRICS:
      row[f"median_{metric}"] = float(group[metric].median()) if group[metric].notna().any() else np.nan
    rows.append(row)
  return pd.DataFrame(rows)


def _write_table(frame: pd.DataFrame, stem: pathlib.Path) -> list[str]:
  frame.to_parquet(stem.with_suffix(".parquet"), index=False)
  frame.to_csv(stem.with_suffix(".csv"), index=False)
  return [stem.with_suffix(".parquet").name, stem.with_suffix(".csv").name]


def _inputs(results_paths: Sequence[str | pathlib.Path], config: AnalyzeConfig) -> dict:
  """What an analysis was made from, as its manifest records it: each results directory with its
  table's SHA-256 (a resumed eval adds rows), and the settings."""
  tables = {}
  for path in results_paths:
    table = pathlib.Path(path) / TABLE_FILE
    tables[str(pathlib.Path(path).resolve())] = hashlib.sha256(table.read_bytes()).hexdigest() if table.is_file() else None
  settings = {
    "importance": dataclasses.asdict(config.importance),
    "group_by": config.group_by.value,
    "renders": config.renders,
  }
  return json.loads(json.dumps({"tables": tables, "settings": settings}, default=str))


def is_current(out_dir: str | pathlib.Path, results_paths: Sequence[str | pathlib.Path], config: AnalyzeConfig) -> bool:
  """Whether out_dir holds an analysis of exactly these results tables with these settings."""
  manifest_path = pathlib.Path(out_dir) / MANIFEST
  try:
    manifest = json.loads(manifest_path.read_text())
  except (OSError, json.JSONDecodeError):
    return False
  return isinstance(manifest, dict) and manifest.get("inputs") == _inputs(results_paths, config)


def analyze(results_paths: Sequence[str | pathlib.Path], out_dir: str | pathlib.Path, config: AnalyzeConfig = AnalyzeConfig()) -> dict:
  """Runs the whole analysis; returns the manifest (also written to out_dir/analysis.json)."""
  out_dir = pathlib.Path(out_dir)
  timings = {}
  start = time.perf_counter()
  results = load_results(results_paths)  # before any folder is made: a bad results path leaves nothing
  out_dir.mkdir(parents=True, exist_ok=True)
  table = results.table

  t = time.perf_counter()
  importance = importance_mod.importance_table(table, config=config.importance, group_by=config.group_by)
  files = _write_table(importance, out_dir / "importance")
  summary = summary_table(table)
  files += _write_table(summary, out_dir / "summary")
  timings["importance_s"] = time.perf_counter() - t

  t = time.perf_counter()
  plot_dir = out_dir / "plots"
  figures = []
  figures += [(p, "Gini importance per metric (★ most important; held-out accuracy under each metric)") for p in plots.importance_bars(importance, plot_dir, config.plots)]
  figures += [(p, "Metric distributions per Young's modulus") for p in plots.metric_distributions(table, plot_dir, config.plots)]
  figures += [(p, "Pickup success versus Young's modulus") for p in plots.pickup_success_vs_modulus(table, plot_dir, config.plots)]
  figures += [(p, "Metrics against their most important features") for p in plots.feature_scatter(table, importance, plot_dir, config.plots)]
  timings["plots_s"] = time.perf_counter() - t

  renders, notices, animation = [], [], None
  if config.renders:
    t = time.perf_counter()
    try:
      from mjdefgrasp.analysis import grasp_renders, render

      render_config = config.render or grasp_renders.GraspRenderConfig()
      images, notices = grasp_renders.render_extremes(results, out_dir / "renders", render_config)
      renders = [(i.path, i.caption) for i in images]
      label = grasp_renders.animation_choice(table)
      if label is not None:
        row = table.loc[label]
        try:
          gif = grasp_renders.animate_grasp(results, label, out_dir / "renders" / f"grasp_{row['object']}_{int(row['grasp_id'])}.gif", render_config)
          animation = (gif.path, gif.caption)
        except InputError as exc:
          notices.append(f"no animation: {exc}")
      else:
        notices.append("no grasp with status ok: no animation")
    except render.RenderUnavailable as exc:
      notices.append(f"renders skipped: {exc}")
    timings["renders_s"] = time.perf_counter() - t
  timings["total_s"] = time.perf_counter() - start

  def rel(p: pathlib.Path) -> str:
    return str(pathlib.Path(p).resolve().relative_to(out_dir.resolve()))

  manifest = {
    "results": [str(pathlib.Path(p).resolve()) for p in results_paths],
    "inputs": _inputs(results_paths, config),
    "runs": [d.run for d in results.dirs],
    "tables": files,
    "importance": "importance.parquet",
    "summary": "summary.parquet",
    "plots": [{"path": rel(p), "caption": c} for p, c in figures],
    "renders": [{"path": rel(p), "caption": c} for p, c in renders],
    "animation": None if animation is None else {"path": rel(animation[0]), "caption": animation[1]},
    "notices": notices,
    "timings": timings,
    "config": {
      "importance": dataclasses.asdict(config.importance),
      "group_by": config.group_by.value,
    },
  }
  (out_dir / MANIFEST).write_text(json.dumps(manifest, indent=2, default=str))
  return manifest
