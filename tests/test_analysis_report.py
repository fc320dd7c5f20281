"""`analyze` + `report` on a synthetic two-modulus prism results directory: files, images, browser load."""

from __future__ import annotations

import base64
import io
import json
import re
import shutil
import subprocess
import time

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from mjdefgrasp.analysis import render
from mjdefgrasp.analysis.importance import IMPORTANCE_COLUMNS
from mjdefgrasp.analysis.synthetic import SyntheticConfig, write_synthetic_results
from mjdefgrasp.cli import analysis_commands
from mjdefgrasp.dataset import schema

MIN_PIXEL_VARIANCE = 20.0  # [8-bit grey levels²]: a blank or single-colour image is far below
BROWSER_TIMEOUT = 300  # [s] a guard against a hung browser on a loaded machine, not a speed target
_IMG = re.compile(r'<img src="data:(image/[a-z+]+);base64,([A-Za-z0-9+/=]+)"')
_CHECK_SCRIPT = (
  "<script>window.addEventListener('load',()=>{const im=[...document.images];"
  "const ok=im.filter(i=>i.complete&&i.naturalWidth>0&&i.naturalHeight>0).length;"
  "const d=document.createElement('div');d.id='imgcheck';d.textContent='loaded '+ok+' of '+im.length;"
  "document.body.appendChild(d);});</script>"
)


def _gl_works() -> bool:
  from mjdefgrasp.mesh.source import load_object

  try:
    render.SceneRenderer(load_object("prism"), config=render.RenderConfig(width=32, height=32)).close()
  except render.RenderUnavailable:
    return False
  return True


@pytest.fixture(scope="module")
def report(tmp_path_factory):
  root = tmp_path_factory.mktemp("analysis")
  results = write_synthetic_results(root / "results", SyntheticConfig(object_name="prism", moduli=(2e5, 2e6), num_grasps=30))
  args = ["--trees", "50", "--seeds", "3"] + ([] if _gl_works() else ["--no-renders"])
  parser = __import__("argparse").ArgumentParser()
  analysis_commands.add_analyze_arguments(parser)
  start = time.perf_counter()
  assert analysis_commands.run_analyze(parser.parse_args([str(results), *args])) == 0
  parser = __import__("argparse").ArgumentParser()
  analysis_commands.add_report_arguments(parser)
  html_path = root / "report.html"
  assert analysis_commands.run_report(parser.parse_args([str(results), "-o", str(html_path), *args])) == 0
  print(f"analyze + report: {time.perf_counter() - start:.1f} s")
  return {"results": results, "analysis": results / "analysis", "html": html_path, "renders": "--no-renders" not in args}


def test_analysis_writes_tables_plots_and_renders(report):
  folder = report["analysis"]
  importance = pd.read_parquet(folder / "importance.parquet")
  assert tuple(importance.columns) == IMPORTANCE_COLUMNS
  assert pd.read_csv(folder / "importance.csv").shape == importance.shape
  # Two moduli pooled: E enters as an eighth feature for every continuous metric.
  assert importance.groupby("metric")["feature"].nunique().eq(len(schema.FEATURE_COLUMNS) + 1).all()
  summary = pd.read_parquet(folder / "summary.parquet")
  assert sorted(summary["young"]) == [2e5, 2e6] and summary["grasps"].eq(30).all()
  manifest = json.loads((folder / "analysis.json").read_text())
  for entry in manifest["plots"]:
    png = folder / entry["path"]
    assert png.stat().st_size > 0 and png.with_suffix(".svg").stat().st_size > 0
  if not report["renders"]:
    pytest.skip("no OpenGL backend: renders not produced")
  assert len(manifest["renders"]) == 6, manifest["notices"]
  gif = Image.open(folder / manifest["animation"]["path"])
  assert gif.n_frames >= 8


def test_every_embedded_image_decodes_and_is_not_blank(report):
  text = report["html"].read_text()
  images = _IMG.findall(text)
  expected = len(json.loads((report["analysis"] / "analysis.json").read_text())["plots"])
  assert len(images) >= expected + (7 if report["renders"] else 0)
  assert "src=\"" not in _IMG.sub("", text), "an image is not embedded"
  for mime, payload in images:
    picture = Image.open(io.BytesIO(base64.b64decode(payload)))
    assert picture.width > 0 and picture.height > 0, mime
    grey = np.asarray(picture.convert("L"), dtype=float)
    assert grey.var() > MIN_PIXEL_VARIANCE, f"{mime} image looks blank (variance {grey.var():.1f})"


def test_report_opens_in_headless_chromium(report, tmp_path):
  browser = shutil.which("chromium") or shutil.which("chromium-browser")
  if browser is None:
    pytest.skip("chromium not installed (apt-get install -y chromium)")
  page = tmp_path / "check.html"
  page.write_text(report["html"].read_text().replace("</body>", _CHECK_SCRIPT + "</body>"))
  # Containers give /dev/shm tens of MB, less than a page of embedded images; a profile of its own
  # keeps the browser off HOME and off any other run's profile lock.
  command = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
             f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=10000"]
  dom = subprocess.run([*command, "--dump-dom", page.as_uri()], capture_output=True, text=True, timeout=BROWSER_TIMEOUT)
  match = re.search(r"loaded (\d+) of (\d+)", dom.stdout)
  assert match, dom.stderr[-2000:]
  loaded, total = int(match[1]), int(match[2])
  assert total > 0 and loaded == total
  shot = tmp_path / "page.png"
  # Judged by the picture it writes: headless Chromium can exit non-zero on teardown after a good shot.
  run = subprocess.run([*command, f"--screenshot={shot}", "--window-size=1200,2000", report["html"].as_uri()],
                       capture_output=True, text=True, timeout=BROWSER_TIMEOUT)
  assert shot.exists(), run.stderr[-2000:]
  grey = np.asarray(Image.open(shot).convert("L"), dtype=float)
  assert grey.var() > MIN_PIXEL_VARIANCE


def test_report_reuses_only_an_analysis_of_the_same_tables_and_settings(tmp_path, capsys):
  from mjdefgrasp.cli.main import main

  results = write_synthetic_results(tmp_path / "results", SyntheticConfig(object_name="prism", moduli=(2e5, 2e6), num_grasps=30))
  settings = ["--trees", "10", "--seeds", "1", "--no-renders"]

  def analyzed(*extra) -> bool:
    assert main(["report", str(results), "-o", str(tmp_path / "report.html"), *settings, *extra]) == 0
    return f"wrote {results / 'analysis'}:" in capsys.readouterr().out

  assert analyzed()  # no analysis yet
  assert not analyzed()  # the same tables and settings: reused
  assert analyzed("--trees", "20")  # other settings
  assert not analyzed("--trees", "20")
  table = pd.read_parquet(results / "results.parquet")
  table.loc[0, "stress_max"] *= 1.01  # as a resumed eval changes the table
  table.to_parquet(results / "results.parquet")
  assert analyzed("--trees", "20")
  assert analyzed("--trees", "20", "--reanalyze")
