"""Figures of a results table (matplotlib, Agg): importance bars, distributions, success vs E, scatter.

Every figure is written as PNG and SVG; functions return the PNG paths.
"""

from __future__ import annotations

import dataclasses
import pathlib

import matplotlib

matplotlib.use("Agg")  # headless: no display on the machines this runs on
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from mjdefgrasp.analysis.importance import FitStatus  # noqa: E402
from mjdefgrasp.analysis.results import CONTINUOUS_METRICS  # noqa: E402

METRIC_LABELS = {
  "pickup_success": "pickup success",
  "stress_max": "max stress [Pa]",
  "deformation_max": "max deformation [m]",
  "strain_energy": "strain energy [J]",
  "linear_instability": "linear fail. acc. [m/s²]",
  "angular_instability": "angular fail. acc. [rad/s²]",
  "deformation_controllability": "deform. controllability [m]",
}
FEATURE_LABELS = {
  "pure_dist": "pure dist.", "perp_dist": "perp. dist.", "num_contacts": "contacts", "edge_dist": "edge dist.",
  "squeeze_dist": "squeeze dist.", "gripper_sep": "gripper sep.", "grav_align": "grav. align.", "young": "E",
}


@dataclasses.dataclass(frozen=True, kw_only=True)
class PlotConfig:
  """dpi: PNG resolution [dots/inch]; top_features: features per metric in the scatter plots;
  formats: file types written."""

  dpi: int = 110
  top_features: int = 2
  formats: tuple[str, ...] = ("png", "svg")


def _save(fig, path: pathlib.Path, config: PlotConfig) -> pathlib.Path:
  path.parent.mkdir(parents=True, exist_ok=True)
  for fmt in config.formats:
    fig.savefig(path.with_suffix(f".{fmt}"), dpi=config.dpi, bbox_inches="tight")
  plt.close(fig)
  return path.with_suffix(".png")


def _safe(name: str) -> str:
  return "".join(c if c.isalnum() or c in "-_." else "_" for c in str(name))


def importance_bars(importance: pd.DataFrame, out_dir: pathlib.Path, config: PlotConfig = PlotConfig()) -> list[pathlib.Path]:
  """Per object (and E group): Gini importance ± SE of each feature, grouped by metric; ★ marks the top feature."""
  paths = []
  for (object_name, young), group in importance.groupby(["object", "young"], dropna=False, sort=True):
    metrics = [m for m in CONTINUOUS_METRICS if m in set(group["metric"])]
    features = list(dict.fromkeys(group["feature"]))
    fig, ax = plt.subplots(figsize=(1.6 * len(metrics) + 2.5, 4.0))
    width = 0.8 / len(features)
    colors = plt.get_cmap("tab10")(np.arange(len(features)) % 10)
    ymax = 0.0
    for j, feature in enumerate(features):
      rows = group[group["feature"] == feature].set_index("metric").reindex(metrics)
      x = np.arange(len(metrics)) + (j - (len(features) - 1) / 2) * width
      ax.bar(x, rows["importance"].fillna(0.0), width, yerr=rows["importance_se"].fillna(0.0), color=colors[j],
             label=FEATURE_LABELS.get(feature, feature), capsize=2, error_kw={"lw": 0.8})
      top = rows["most_important"].fillna(False).to_numpy(dtype=bool)
      heights = (rows["importance"] + rows["importance_se"]).fillna(0.0).to_numpy()
      ymax = max(ymax, float(np.nanmax(heights)) if heights.size else 0.0)
      for xi, hi in zip(x[top], heights[top]):
        ax.text(xi, hi + 0.01, "★", ha="center", va="bottom", fontsize=11)
    labels = []
    for metric in metrics:
      first = group[group["metric"] == metric].iloc[0]
      if first["status"] == FitStatus.OK.value:
        acc = f"acc {first['accuracy']:.2f}±{first['accuracy_se']:.2f}\n(chance {first['chance_accuracy']:.2f})"
      else:
        acc = f"not fitted:\n{first['status']}"
      labels.append(f"{METRIC_LABELS.get(metric, metric).split(' [')[0]}\n{acc}")
    ax.set_xticks(np.arange(len(metrics)), labels, fontsize=7)
    ax.set_ylabel("Gini importance")
    ax.set_ylim(0, max(0.3, ymax * 1.15 + 0.03))
    title = f"{object_name}" + ("" if pd.isna(young) else f", E = {young:g} Pa")
    ax.set_title(f"Feature importance: {title} (★ most important)")
    ax.legend(fontsize=7, ncol=4, loc="upper right")
    suffix = "" if pd.isna(young) else f"_E{young:g}"
    paths.append(_save(fig, out_dir / f"importance_{_safe(object_name)}{suffix}", config))
  return paths


def metric_distributions(table: pd.DataFrame, out_dir: pathlib.Path, config: PlotConfig = PlotConfig()) -> list[pathlib.Path]:
  """Per object: each continuous metric's distribution per Young's modulus (box plot + points)."""
  paths = []
  rng = np.random.default_rng(0)  # jitter only
  for object_name, group in table.groupby("object", sort=True):
    moduli = sorted(group["young"].unique())
    fig, axes = plt.subplots(2, 3, figsize=(11, 6))
    for ax, metric in zip(axes.ravel(), CONTINUOUS_METRICS):
      data = [group.loc[group["young"] == e, metric].dropna().to_numpy() for e in moduli]
      positions = np.arange(len(moduli))
      nonempty = [i for i, d in enumerate(data) if d.size]
      if nonempty:
        ax.boxplot([data[i] for i in nonempty], positions=positions[nonempty], widths=0.5, showfliers=False)
      for i in nonempty:
        ax.plot(i + rng.uniform(-0.15, 0.15, data[i].size), data[i], ".", alpha=0.5, ms=4)
      ax.set_xticks(positions, [f"{e:.0e}" for e in moduli])
      ax.set_xlabel("E [Pa]")
      ax.set_title(METRIC_LABELS.get(metric, metric), fontsize=9)
    fig.suptitle(f"{object_name}: metric distributions per Young's modulus")
    fig.tight_layout()
    paths.append(_save(fig, out_dir / f"distributions_{_safe(object_name)}", config))
  return paths


def pickup_success_vs_modulus(table: pd.DataFrame, out_dir: pathlib.Path, config: PlotConfig = PlotConfig()) -> list[pathlib.Path]:
  """Pickup success rate (± binomial standard error) versus E, one line per object."""
  fig, ax = plt.subplots(figsize=(5.5, 3.8))
  for object_name, group in table.groupby("object", sort=True):
    stats = group.dropna(subset=["pickup_success"]).groupby("young")["pickup_success"].agg(["mean", "count"])
    se = np.sqrt(stats["mean"] * (1 - stats["mean"]) / stats["count"].clip(lower=1))
    ax.errorbar(stats.index, stats["mean"], yerr=se, marker="o", capsize=3, label=str(object_name))
  ax.set_xscale("log")
  ax.set_ylim(-0.05, 1.05)
  ax.set_xlabel("Young's modulus E [Pa]")
  ax.set_ylabel("pickup success rate")
  ax.set_title("Pickup success versus E")
  ax.legend(fontsize=8)
  return [_save(fig, out_dir / "pickup_success_vs_E", config)]


def feature_scatter(table: pd.DataFrame, importance: pd.DataFrame, out_dir: pathlib.Path, config: PlotConfig = PlotConfig()) -> list[pathlib.Path]:
  """Per object: each metric against its most important features, coloured by E."""
  paths = []
  for object_name, group in table.groupby("object", sort=True):
    imp = importance[(importance["object"] == object_name) & (importance["status"] == FitStatus.OK.value)]
    metrics = [m for m in CONTINUOUS_METRICS if m in set(imp["metric"])]
    if not metrics:
      continue
    k = config.top_features
    fig, axes = plt.subplots(len(metrics), k, figsize=(3.4 * k, 2.4 * len(metrics)), squeeze=False)
    moduli = sorted(group["young"].unique())
    colors = plt.get_cmap("viridis")(np.linspace(0, 0.85, max(len(moduli), 1)))
    for row, metric in enumerate(metrics):
      # One E group per object under GroupBy.OBJECT; under OBJECT_MODULUS take the first.
      ranked = imp[imp["metric"] == metric].sort_values(["young", "rank"]).drop_duplicates("feature")
      ranked = ranked.sort_values("rank").head(k)
      for col in range(k):
        ax = axes[row, col]
        if col >= len(ranked):
          ax.axis("off")
          continue
        feature = ranked.iloc[col]["feature"]
        for e, color in zip(moduli, colors):
          sub = group[group["young"] == e]
          ax.scatter(sub[feature], sub[metric], s=8, color=color, alpha=0.7, label=f"E={e:.0e}")
        ax.set_xlabel(f"{FEATURE_LABELS.get(feature, feature)} (rank {int(ranked.iloc[col]['rank'])})", fontsize=8)
        ax.set_ylabel(METRIC_LABELS.get(metric, metric), fontsize=7)
        ax.tick_params(labelsize=7)
        if row == 0 and col == 0:
          ax.legend(fontsize=6)
    fig.suptitle(f"{object_name}: metrics against their top features")
    fig.tight_layout()
    paths.append(_save(fig, out_dir / f"scatter_{_safe(object_name)}", config))
  return paths
