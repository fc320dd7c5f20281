"""Which grasp features predict which metric: random forests on top vs bottom percentiles.

As in the DefGraspSim paper: per continuous metric, the grasps in the top and bottom 30th
percentile are labelled 1 / 0 and a random-forest classifier is fitted from the 7 grasp features
(plus Young's modulus when several moduli are pooled). The Gini (mean decrease in impurity)
importance is averaged over every tree of several seeded forests; its standard error is the
spread over those trees / √(number of trees). Each seed also holds out a stratified test split,
so a metric the features cannot predict shows up as accuracy near chance.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import Sequence

import numpy as np
import pandas as pd
from sklearn.ensemble import RandomForestClassifier
from sklearn.model_selection import train_test_split

from mjdefgrasp.analysis.results import CONTINUOUS_METRICS
from mjdefgrasp.dataset import schema
from mjdefgrasp.errors import InputError

MODULUS_FEATURE = "young"  # added as a feature when moduli are pooled


class GroupBy(enum.Enum):
  """Which rows one classifier sees."""

  OBJECT = "object"  # all moduli of an object pooled, E as an extra feature (the paper)
  OBJECT_MODULUS = "object_modulus"  # one classifier per (object, E)


class FitStatus(enum.Enum):
  OK = "ok"
  TOO_FEW_SAMPLES = "too_few_samples"  # fewer than min_per_class grasps in a class
  CONSTANT_METRIC = "constant_metric"  # the percentiles coincide: no top/bottom split


@dataclasses.dataclass(frozen=True, kw_only=True)
class ImportanceConfig:
  """Classifier settings.

  Attributes:
    fraction: top and bottom fraction of grasps labelled [-] (paper: 0.3, the 30th percentile).
    num_trees: trees per forest.
    num_seeds: forests (and held-out splits) per metric; importances pool their trees.
    seed: first seed; forest k uses seed + k.
    test_fraction: held-out share of the labelled grasps [-].
    min_per_class: fewest grasps per class in the training split for a fit (the held-out split
      needs at least min_test_per_class).
    min_test_per_class: fewest held-out grasps per class.
    min_samples_leaf: forest leaf size (sklearn's default 1 memorises small tables).
    n_jobs: sklearn worker processes (1 keeps runs reproducible and light on small machines).
  """

  fraction: float = 0.3
  num_trees: int = 100
  num_seeds: int = 5
  seed: int = 0
  test_fraction: float = 0.3
  min_per_class: int = 4
  min_test_per_class: int = 2
  min_samples_leaf: int = 1
  n_jobs: int = 1

  def __post_init__(self):
    if not 0.0 < self.fraction <= 0.5:
      raise InputError(f"percentile fraction must be in (0, 0.5], got {self.fraction:g}")
    if not 0.0 < self.test_fraction < 1.0:
      raise InputError(f"held-out fraction must be in (0, 1), got {self.test_fraction:g}")
    if self.num_trees < 1 or self.num_seeds < 1:
      raise InputError("need at least one tree and one seed")


@dataclasses.dataclass(frozen=True, kw_only=True)
class MetricImportance:
  """One metric's classifier.

  features: feature names, shape (F,).
  importance: mean Gini importance per feature [-] (sums to 1), shape (F,).
  importance_se: its standard error over trees and seeds, shape (F,).
  accuracy: mean held-out accuracy [-]; accuracy_se: its standard error over seeds.
  chance: held-out accuracy of always guessing the majority class [-].
  num_top, num_bottom: labelled grasps per class.
  status: whether the fit ran (NaN figures otherwise).
  """

  features: tuple[str, ...]
  importance: np.ndarray
  importance_se: np.ndarray
  accuracy: float
  accuracy_se: float
  chance: float
  num_top: int
  num_bottom: int
  status: FitStatus


def percentile_labels(values: np.ndarray, fraction: float) -> tuple[np.ndarray, np.ndarray]:
  """Which values are in the bottom / top `fraction` (mask, shape (S,)) and their label (1 = top).

  Values equal to both percentiles (ties when the percentiles coincide) are left out.
  """
  values = np.asarray(values, dtype=float)
  low, high = np.quantile(values, [fraction, 1.0 - fraction])
  bottom = values <= low
  top = values >= high
  keep = bottom ^ top
  return keep, top[keep].astype(np.int64)


def _not_fitted(features, status, num_top=0, num_bottom=0) -> MetricImportance:
  nan = np.full(len(features), np.nan)
  return MetricImportance(
    features=tuple(features), importance=nan, importance_se=nan.copy(), accuracy=np.nan, accuracy_se=np.nan,
    chance=np.nan, num_top=num_top, num_bottom=num_bottom, status=status,
  )


def metric_importance(
  x: np.ndarray, values: np.ndarray, feature_names: Sequence[str], config: ImportanceConfig = ImportanceConfig()
) -> MetricImportance:
  """Random-forest Gini importance of features `x` (S, F) for classifying top vs bottom `values` (S,)."""
  x = np.asarray(x, dtype=float)
  values = np.asarray(values, dtype=float)
  finite = np.isfinite(values) & np.isfinite(x).all(axis=1)
  x, values = x[finite], values[finite]
  if values.size == 0:
    return _not_fitted(feature_names, FitStatus.TOO_FEW_SAMPLES)
  keep, labels = percentile_labels(values, config.fraction)
  num_top, num_bottom = int(labels.sum()), int((labels == 0).sum())
  if num_top == 0 or num_bottom == 0:
    status = FitStatus.CONSTANT_METRIC if values.size >= 2 * config.min_per_class else FitStatus.TOO_FEW_SAMPLES
    return _not_fitted(feature_names, status, num_top, num_bottom)
  smallest = min(num_top, num_bottom)
  if smallest * config.test_fraction < config.min_test_per_class or smallest * (1 - config.test_fraction) < config.min_per_class:
    return _not_fitted(feature_names, FitStatus.TOO_FEW_SAMPLES, num_top, num_bottom)
  x = x[keep]
  per_tree, accuracy, chance = [], [], []
  for k in range(config.num_seeds):
    seed = config.seed + k
    x_train, x_test, y_train, y_test = train_test_split(
      x, labels, test_size=config.test_fraction, stratify=labels, random_state=seed
    )
    forest = RandomForestClassifier(
      n_estimators=config.num_trees, criterion="gini", min_samples_leaf=config.min_samples_leaf,
      random_state=seed, n_jobs=config.n_jobs,
    ).fit(x_train, y_train)
    per_tree.extend(tree.feature_importances_ for tree in forest.estimators_)
    accuracy.append(forest.score(x_test, y_test))
    chance.append(max(y_test.mean(), 1.0 - y_test.mean()))
  per_tree = np.array(per_tree)
  accuracy = np.array(accuracy)
  return MetricImportance(
    features=tuple(feature_names),
    importance=per_tree.mean(axis=0),
    importance_se=per_tree.std(axis=0, ddof=1) / np.sqrt(len(per_tree)) if len(per_tree) > 1 else np.zeros(x.shape[1]),
    accuracy=float(accuracy.mean()),
    accuracy_se=float(accuracy.std(ddof=1) / np.sqrt(accuracy.size)) if accuracy.size > 1 else 0.0,
    chance=float(np.mean(chance)),
    num_top=num_top,
    num_bottom=num_bottom,
    status=FitStatus.OK,
  )


IMPORTANCE_COLUMNS = (
  "object", "young", "metric", "feature", "importance", "importance_se", "rank", "most_important",
  "accuracy", "accuracy_se", "chance_accuracy", "num_top", "num_bottom", "status",
)
"""One row per (object, E group, metric, feature); young is NaN where moduli are pooled."""


def importance_table(
  table: pd.DataFrame,
  *,
  config: ImportanceConfig = ImportanceConfig(),
  group_by: GroupBy = GroupBy.OBJECT,
  metrics: Sequence[str] = CONTINUOUS_METRICS,
) -> pd.DataFrame:
  """Importance of every feature for every continuous metric, per object (or object and E).

  Rows of any status enter: a metric that is NaN (test not run) drops the row for that metric only.
  """
  unknown = [m for m in metrics if m not in table.columns]
  if unknown:
    raise InputError(f"results table has no metric column {', '.join(unknown)}")
  keys = ["object"] if group_by is GroupBy.OBJECT else ["object", "young"]
  rows = []
  for key, group in table.groupby(keys, sort=True):
    key = key if isinstance(key, tuple) else (key,)
    object_name = key[0]
    young = float(key[1]) if group_by is GroupBy.OBJECT_MODULUS else np.nan
    features = list(schema.FEATURE_COLUMNS)
    if group_by is GroupBy.OBJECT and group["young"].nunique() > 1:
      features.append(MODULUS_FEATURE)
    x = group[features].to_numpy(dtype=float)
    for metric in metrics:
      result = metric_importance(x, group[metric].to_numpy(dtype=float), features, config)
      order = np.argsort(-np.nan_to_num(result.importance, nan=-1.0), kind="stable")
      rank = np.empty(len(features), dtype=np.int64)
      rank[order] = np.arange(1, len(features) + 1)
      for j, feature in enumerate(features):
        rows.append({
          "object": object_name, "young": young, "metric": metric, "feature": feature,
          "importance": result.importance[j], "importance_se": result.importance_se[j],
          "rank": int(rank[j]), "most_important": bool(result.status is FitStatus.OK and rank[j] == 1),
          "accuracy": result.accuracy, "accuracy_se": result.accuracy_se, "chance_accuracy": result.chance,
          "num_top": result.num_top, "num_bottom": result.num_bottom, "status": result.status.value,
        })
  return pd.DataFrame(rows, columns=list(IMPORTANCE_COLUMNS))
