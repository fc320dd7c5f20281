"""``mjdefgrasp report``: one self-contained HTML file (images inlined as data URIs)."""

from __future__ import annotations

import base64
import html
import json
import pathlib

import pandas as pd

from mjdefgrasp.analysis.pipeline import MANIFEST
from mjdefgrasp.errors import InputError

_MIME = {".png": "image/png", ".gif": "image/gif", ".svg": "image/svg+xml", ".jpg": "image/jpeg"}

_STYLE = """
body { font-family: sans-serif; margin: 2em; max-width: 1200px; color: #222; }
table { border-collapse: collapse; font-size: 12px; margin-bottom: 1em; }
td, th { border: 1px solid #ccc; padding: 2px 6px; text-align: right; }
th { background: #eee; }
figure { margin: 1em 0; }
figcaption { font-size: 13px; color: #555; }
img { max-width: 100%; border: 1px solid #ddd; }
pre { background: #f6f6f6; padding: 0.5em; font-size: 11px; overflow-x: auto; max-height: 30em; }
.notice { color: #a50; }
.wide { overflow-x: auto; }
"""


def _data_uri(path: pathlib.Path) -> str:
  mime = _MIME.get(path.suffix.lower())
  if mime is None:
    raise InputError(f"{path}: cannot embed a {path.suffix} file")
  return f"data:{mime};base64,{base64.b64encode(path.read_bytes()).decode('ascii')}"


def _figure(folder: pathlib.Path, entry: dict) -> str:
  path = folder / entry["path"]
  caption = html.escape(entry["caption"])
  return f'<figure><img src="{_data_uri(path)}" alt="{caption}"><figcaption>{caption}</figcaption></figure>'


def _importance_html(importance: pd.DataFrame) -> str:
  if importance.empty:
    return "<p>No importance rows.</p>"
  frame = importance.copy()
  frame["value"] = [
    ("★ " if top else "") + (f"{imp:.3f} ± {se:.3f}" if pd.notna(imp) else "—")
    for imp, se, top in zip(frame["importance"], frame["importance_se"], frame["most_important"])
  ]
  frame["young"] = frame["young"].map(lambda e: "pooled" if pd.isna(e) else f"{e:g}")
  pivot = frame.pivot_table(index=["object", "young", "metric"], columns="feature", values="value", aggfunc="first", sort=False)
  first = frame.drop_duplicates(["object", "young", "metric"]).set_index(["object", "young", "metric"])
  pivot["held-out accuracy"] = [
    f"{a:.2f} ± {s:.2f} (chance {c:.2f})" if pd.notna(a) else st
    for a, s, c, st in zip(first["accuracy"], first["accuracy_se"], first["chance_accuracy"], first["status"])
  ]
  pivot["top / bottom"] = [f"{t} / {b}" for t, b in zip(first["num_top"], first["num_bottom"])]
  return pivot.to_html(escape=True)


def write_report(analysis_dir: str | pathlib.Path, output: str | pathlib.Path, *, title: str = "mjdefgrasp report") -> pathlib.Path:
  """Writes the HTML report of an analysis folder (the output of pipeline.analyze)."""
  folder = pathlib.Path(analysis_dir)
  manifest_path = folder / MANIFEST
  if not manifest_path.is_file():
    raise InputError(f"{folder}: no {MANIFEST}; run `mjdefgrasp analyze` first")
  manifest = json.loads(manifest_path.read_text())
  importance = pd.read_parquet(folder / manifest["importance"])
  summary = pd.read_parquet(folder / manifest["summary"])
  parts = [
    f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title><style>{_STYLE}</style></head><body>",
    f"<h1>{html.escape(title)}</h1>",
    "<h2>Run configuration</h2>",
  ]
  for path, run in zip(manifest["results"], manifest["runs"]):
    parts.append(f"<h3>{html.escape(path)}</h3><pre>{html.escape(json.dumps(run, indent=2, default=str))}</pre>")
  parts.append("<h2>Summary</h2><div class='wide'>" + summary.to_html(index=False, float_format=lambda v: f"{v:.4g}") + "</div>")
  parts.append("<h2>Plots</h2>" + "".join(_figure(folder, e) for e in manifest["plots"]))
  parts.append("<h2>Renders</h2>")
  if manifest.get("animation"):
    parts.append(_figure(folder, manifest["animation"]))
  parts.append("".join(_figure(folder, e) for e in manifest["renders"]))
  parts.append("<h2>Feature importance</h2><div class='wide'>" + _importance_html(importance) + "</div>")
  if manifest.get("notices"):
    parts.append("<h2>Notices</h2><ul>" + "".join(f"<li class='notice'>{html.escape(n)}</li>" for n in manifest["notices"]) + "</ul>")
  timings = ", ".join(f"{k} {v:.1f}" for k, v in manifest.get("timings", {}).items())
  parts.append(f"<p><small>analysis timings [s]: {html.escape(timings)}</small></p></body></html>")
  output = pathlib.Path(output)
  output.parent.mkdir(parents=True, exist_ok=True)
  output.write_text("\n".join(parts), encoding="utf-8")
  return output
