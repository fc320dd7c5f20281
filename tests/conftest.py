"""Shared fixtures: an isolated mesher cache per test session, and small objects."""

from __future__ import annotations

import os

import pytest


@pytest.fixture(scope="session", autouse=True)
def _isolated_cache(tmp_path_factory):
  # Tests must not depend on (or pollute) the user's ~/.cache/mjdefgrasp.
  previous = os.environ.get("MJDEFGRASP_CACHE")
  os.environ["MJDEFGRASP_CACHE"] = str(tmp_path_factory.mktemp("mjdefgrasp-cache"))
  yield
  if previous is None:
    os.environ.pop("MJDEFGRASP_CACHE", None)
  else:
    os.environ["MJDEFGRASP_CACHE"] = previous
