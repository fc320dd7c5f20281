"""Random-forest importance pipeline: a feature that determines a metric must rank first."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from mjdefgrasp.analysis import importance as imp
from mjdefgrasp.analysis.directions import unit_directions
from mjdefgrasp.analysis.results import load_results
from mjdefgrasp.analysis.synthetic import determined_table
from mjdefgrasp.dataset import schema
from mjdefgrasp.errors import InputError

FAST = imp.ImportanceConfig(num_trees=40, num_seeds=3)


@pytest.mark.parametrize("feature", ["perp_dist", "grav_align", "num_contacts"])
def test_determining_feature_gets_largest_importance(feature):
  table = determined_table(200, feature=feature, metric="stress_max", seed=1)
  result = imp.importance_table(table, config=FAST, metrics=["stress_max"])
  assert set(result["status"]) == {imp.FitStatus.OK.value}
  top = result.loc[result["importance"].idxmax()]
  assert top["feature"] == feature and top["most_important"] and top["rank"] == 1
  # A clean one-feature rule is learnt: held-out accuracy well above chance.
  assert top["accuracy"] > 0.9 > top["chance_accuracy"]
  others = result[result["feature"] != feature]
  assert (top["importance"] - 3 * top["importance_se"]) > others["importance"].max()
  assert np.isclose(result["importance"].sum(), 1.0)


def test_pooled_moduli_add_young_as_a_feature_and_it_can_win():
  table = determined_table(200, feature="edge_dist", metric="strain_energy", seed=2, moduli=(2e5, 2e6))
  # Make E, not edge_dist, decide strain energy.
  table["strain_energy"] = np.log10(table["young"]) + 0.01 * np.random.default_rng(0).random(len(table))
  result = imp.importance_table(table, config=FAST, metrics=["strain_energy"])
  assert imp.MODULUS_FEATURE in set(result["feature"])
  assert result.loc[result["importance"].idxmax(), "feature"] == imp.MODULUS_FEATURE
  per_modulus = imp.importance_table(table, config=FAST, metrics=["strain_energy"], group_by=imp.GroupBy.OBJECT_MODULUS)
  assert imp.MODULUS_FEATURE not in set(per_modulus["feature"])
  assert sorted(per_modulus["young"].unique()) == [2e5, 2e6]


def test_unpredictable_metric_shows_chance_accuracy():
  table = determined_table(300, feature="perp_dist", metric="stress_max", seed=3)
  result = imp.importance_table(table, config=FAST, metrics=["linear_instability"])  # pure noise
  first = result.iloc[0]
  assert first["status"] == imp.FitStatus.OK.value
  assert abs(first["accuracy"] - 0.5) < 0.15


def test_percentile_labels_split_and_ties():
  values = np.arange(10.0)
  keep, labels = imp.percentile_labels(values, 0.3)
  assert keep.tolist() == [True] * 3 + [False] * 4 + [True] * 3
  assert labels.tolist() == [0, 0, 0, 1, 1, 1]
  keep, labels = imp.percentile_labels(np.ones(10), 0.3)
  assert not keep.any() and labels.size == 0


def test_small_or_constant_metrics_are_reported_not_fitted():
  table = determined_table(200, feature="perp_dist", seed=4)
  table["angular_instability"] = 50.0  # every grasp at the cap
  small = table.iloc[:8].copy()
  result = imp.importance_table(table, config=FAST, metrics=["angular_instability"])
  assert set(result["status"]) == {imp.FitStatus.CONSTANT_METRIC.value}
  assert result["importance"].isna().all() and not result["most_important"].any()
  result = imp.importance_table(small, config=FAST, metrics=["stress_max"])
  assert set(result["status"]) == {imp.FitStatus.TOO_FEW_SAMPLES.value}


def test_nan_metric_rows_are_dropped_per_metric():
  table = determined_table(200, feature="squeeze_dist", metric="deformation_max", seed=5)
  table.loc[table.index[:50], "deformation_max"] = np.nan
  table.loc[table.index[:50], "status"] = schema.GraspStatus.DROPPED.value
  result = imp.importance_table(table, config=FAST, metrics=["deformation_max"])
  first = result.iloc[0]
  assert first["num_top"] + first["num_bottom"] <= 0.6 * 150 + 2
  assert result.loc[result["importance"].idxmax(), "feature"] == "squeeze_dist"


def test_bad_config_and_results_raise_input_error(tmp_path):
  with pytest.raises(InputError):
    imp.ImportanceConfig(fraction=0.7)
  with pytest.raises(InputError):
    load_results([tmp_path])
  pd.DataFrame({"object": ["a"]}).to_parquet(tmp_path / "results.parquet")
  with pytest.raises(InputError, match="missing columns"):
    load_results([tmp_path])


def test_sixteen_directions_match_the_protocol():
  d = unit_directions()
  assert d.shape == (16, 3)
  assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
  polar = np.rad2deg(np.arccos(d[:, 2]))
  assert np.allclose(polar, [30] * 4 + [90] * 8 + [150] * 4)
  # Every direction's antipode is in the set.
  assert all(np.min(np.linalg.norm(d + v, axis=1)) < 1e-12 for v in d)


def test_arrays_are_found_by_rounded_modulus_and_grasp_id(tmp_path):
  import h5py

  from mjdefgrasp.analysis.results import ResultsDir

  (tmp_path / "arrays").mkdir()
  with h5py.File(tmp_path / "arrays" / "cube_E2e5.h5", "w") as h5:
    h5["grasp_id"] = np.array([3, 7, 9])
    h5["pickup_success"] = np.array([True, False, True])
  results = ResultsDir(path=tmp_path, table=pd.DataFrame(), run={})
  got = results.read_arrays("cube", 2e5, ["pickup_success", "absent"], [9, 3, 9])
  assert list(got) == ["pickup_success"] and got["pickup_success"].tolist() == [True, True, True]
  assert results.array_file("cube", 2e6) is None
  with pytest.raises(InputError, match="no arrays for grasp 4"):
    results.read_arrays("cube", 2e5, ["pickup_success"], [4])
