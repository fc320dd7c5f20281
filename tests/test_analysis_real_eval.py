"""`analyze` + `report` on a results directory written by a real `evaluate` run (two moduli)."""

from __future__ import annotations

import base64
import io
import re

import numpy as np
from PIL import Image

from mjdefgrasp.api import evaluate
from mjdefgrasp.cli.main import main
from mjdefgrasp.protocol.config import PickupConfig, ProtocolConfig

_IMG = re.compile(r'<img src="data:(image/[a-z+]+);base64,([A-Za-z0-9+/=]+)"')
MIN_PIXEL_VARIANCE = 20.0  # [8-bit grey levels²]


def test_analyze_and_report_a_real_eval_directory(tmp_path):
  results = tmp_path / "results"
  table = evaluate("prism", young=(2e5, 2e6), grasps=3, tests="pickup", out=results, seed=1, jobs=2, progress=False,
                   protocol=ProtocolConfig(pickup=PickupConfig(hold_time=0.3)))
  assert len(table) == 6
  assert main(["analyze", str(results), "--trees", "30", "--seeds", "2"]) == 0
  assert main(["report", str(results), "-o", str(tmp_path / "report.html"), "--trees", "30", "--seeds", "2"]) == 0
  html = (tmp_path / "report.html").read_text()
  images = _IMG.findall(html)
  assert images, "the report embeds its images"
  for mime, data in images:
    if mime == "image/svg+xml":
      assert len(base64.b64decode(data)) > 100
      continue
    image = Image.open(io.BytesIO(base64.b64decode(data))).convert("L")
    assert min(image.size) > 0
    assert np.asarray(image, dtype=np.float64).var() > MIN_PIXEL_VARIANCE
  for column in ("pickup_success", "stress_max"):
    assert column in html
