"""``report.html``: the calibration report as one self-contained page a person opens.

Everything inline (the plots as PNG data URIs, the styles), nothing fetched: it opens from
a mail attachment or an archive the same. Sections: the verdict (train and held-out
residuals against the Cramér–Rao floor), warnings, what the data determined (free, fixed
and unobservable parameters), the parameter table, noise and outliers, the plots.
"""

from __future__ import annotations

import base64
import html
from pathlib import Path
from typing import Any

__all__ = ["html_report"]

_STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 72em; color: #222; }
h1 { font-size: 1.6em; } h2 { font-size: 1.2em; margin-top: 1.6em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.6em; text-align: right; }
th { background: #f2f2f2; } td.name, th.name { text-align: left; }
.warn { background: #fff4e5; border-left: 4px solid #e69500; padding: 0.5em 1em; }
.ok { background: #eef8ee; border-left: 4px solid #3a3; padding: 0.5em 1em; }
.muted { color: #666; font-size: 0.9em; } tr.fixed td { color: #888; }
figure { display: inline-block; margin: 0.5em; } img { max-width: 100%; border: 1px solid #ddd; }
"""


def _e(x: Any) -> str:
    return html.escape(str(x))


def _mm(x: float | None) -> str:
    return "–" if x is None else f"{x:.3f}"


def _table(head: list[str], rows: list[list[str]], classes: list[str] | None = None,
           name_cols: int = 1) -> str:
    th = "".join(f'<th class="name">{_e(h)}</th>' if i < name_cols else f"<th>{_e(h)}</th>"
                 for i, h in enumerate(head))
    body = []
    for k, row in enumerate(rows):
        cls = f' class="{classes[k]}"' if classes and classes[k] else ""
        tds = "".join(f'<td class="name">{c}</td>' if i < name_cols else f"<td>{c}</td>"
                      for i, c in enumerate(row))
        body.append(f"<tr{cls}>{tds}</tr>")
    return f"<table><thead><tr>{th}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _verdict(s: dict[str, Any]) -> str:
    ext, cv = s.get("validation"), s.get("crossval")
    held = ext["heldout"] if ext else (cv["heldout"] if cv else None)
    names = {"nominal": "nominal", "registration_only": "registration only",
             "calibrated": "calibrated"}
    rows = []
    for key, label in names.items():
        tr = s["train"][key]
        h = held[key] if held else None
        rows.append([_e(label), _mm(tr["rms"]), _mm(tr["max"]),
                     _mm(h["rms"] if h else None), _mm(h["max"] if h else None)])
    out = [_table(["", "train RMS (mm)", "train max", "held-out RMS", "held-out max"], rows)]
    if ext or cv:
        src = ext or cv
        where = "the external validation set" if ext else f"{cv['k']}-fold cross-validation"
        reached = src["heldout"]["calibrated"]["rms"]
        out.append(f"<p>Held-out figures from {_e(where)}. Cramér–Rao floor of the held-out "
                   f"RMS: {src['floor_heldout_rms']:.3f} mm; reached {reached:.3f} mm = "
                   f"<b>{reached / src['floor_heldout_rms']:.2f}×</b> the floor.</p>")
    else:
        out.append('<p class="muted">No held-out figures: no validation set and '
                   "cross-validation off.</p>")
    return "\n".join(out)


def _warnings(s: dict[str, Any]) -> str:
    ws = list(s["fit"].get("warnings", []))
    ws += list((s.get("marker") or {}).get("warnings", []))
    if not ws:
        return '<div class="ok">No warnings.</div>'
    return '<div class="warn"><ul>' + "".join(f"<li>{_e(w)}</li>" for w in ws) + "</ul></div>"


def _determined(s: dict[str, Any]) -> str:
    ident = s["identifiability"]
    out = [f"<p>{len(s['free'])} parameters identified from the data ({ident['count']} well "
           f"determined; numerical rank {ident['rank']}, condition number "
           f"{ident['condition_number']:.1f}); {len(ident['fixed_at_nominal'])} held at "
           "their nominal values.</p>"]
    nulls = ident.get("null_directions") or []
    if nulls:
        items = "".join(f"<li>{_e(d.get('combination', d))}</li>" for d in nulls[:12])
        out.append(f"<p>Directions the data cannot see at all ({len(nulls)}; gauges, fixed "
                   f"by the priors):</p><ul>{items}</ul>")
    if ident.get("weak"):
        out.append(f"<p>Visible but weak (left at nominal): {_e(', '.join(ident['weak']))}.</p>")
    corr = s.get("correlations") or []
    if corr:
        out.append("<p>Correlations above 0.9: " + _e(", ".join(
            f"{c['a']}~{c['b']} ({c['rho']:+.2f})" for c in corr[:8])) + ".</p>")
    return "\n".join(out)


def _params(result: Any) -> str:
    from spfinger.calib.frames import params_frame

    table = params_frame(result)
    rows, classes = [], []
    for name, r in table.iterrows():
        z = r["correction"] / r["prior_sigma"] if r["prior_sigma"] > 0 else float("nan")
        rows.append([_e(name), _e(r["unit"]), f"{r['value']:.5g}",
                     "–" if r["status"] == "fixed" else f"{r['sigma']:.2g}",
                     f"{r['nominal']:.5g}", f"{r['prior_sigma']:.2g}",
                     "–" if r["status"] == "fixed" else f"{z:+.2f}", _e(r["status"])])
        classes.append("fixed" if r["status"] == "fixed" else "")
    return _table(["parameter", "unit", "value", "σ", "nominal", "tolerance",
                   "correction / tolerance", "status"], rows, classes)


def _noise(s: dict[str, Any]) -> str:
    from spfinger.calib.noise import outlier_text

    noise = s.get("noise") or {"datasets": [], "outliers": []}
    rows = [[_e(Path(d["source"]).name), _e(", ".join(f"{v:.4g}" for v in d["sigma"])),
             _e({"stated": "as stated", "estimated": "estimated from the residuals"}.get(
                 d["from"], d["from"])), f"{d['redundancy']:.0f}"]
            for d in noise["datasets"]]
    out = [_table(["dataset", "σ", "from", "degrees of freedom"], rows, name_cols=1)]
    out.append(f"<p>Noise check s/σ = {s['fit']['noise_ratio']:.2f} (1: σ and the model "
               "explain the residuals).</p>")
    if noise["outliers"]:
        out.append(f"<p>{len(noise['outliers'])} outlier(s) left out of the fit: "
                   + _e("; ".join(outlier_text(o) for o in noise["outliers"][:20])) + "</p>")
    return "\n".join(out)


def _figures(images: list[Path]) -> str:
    out = []
    for p in images:
        data = base64.b64encode(p.read_bytes()).decode("ascii")
        caption = p.stem.replace("_", " ")
        out.append(f'<figure><img src="data:image/png;base64,{data}" alt="{_e(caption)}">'
                   f"<figcaption>{_e(caption)}</figcaption></figure>")
    return "\n".join(out) if out else '<p class="muted">Plots were not made (--no-plots).</p>'


def _simulated(result: Any) -> str:
    """A banner when a dataset was made by the simulator (its sidecar says so)."""
    sim = [Path(d.source).name for d in result.datasets
           if str(d.meta.get("made_by", "")).startswith("spfinger sim")]
    if not sim:
        return ""
    return (f'<div class="warn">Simulated data ({_e(", ".join(sim))}, made by spfinger\'s '
            "simulator): these figures describe the simulated finger and the simulator's "
            "assumed error sources, not a real finger.</div>")


def html_report(result: Any, images: list[Path]) -> str:
    """The page for ``result`` (a :class:`CalibrationResult`) with the PNG ``images``."""
    from spfinger.calib.report import summary_table

    s = result.summary
    prov = result.params.extra.get("provenance", {})
    datasets = ", ".join(Path(d["path"]).name for d in s.get("datasets", []))
    return "\n".join([
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
        "<title>spfinger calibration report</title>", f"<style>{_STYLE}</style></head><body>",
        "<h1>Calibration report</h1>",
        f'<p class="muted">{_e(prov.get("made_by", "spfinger calibrate"))} '
        f'{_e(prov.get("version", ""))}, {_e(prov.get("date", ""))}; data: {_e(datasets)}</p>',
        _simulated(result),
        "<h2>Residuals</h2>", _verdict(s),
        "<h2>Warnings</h2>", _warnings(s),
        "<h2>What the data determined</h2>", _determined(s),
        "<h2>Parameters</h2>", _params(result),
        "<h2>Noise and outliers</h2>", _noise(s),
        "<h2>Plots</h2>", _figures(images),
        "<h2>Summary as the command printed it</h2>",
        f"<pre>{_e(summary_table(s))}</pre>",
        "</body></html>", ""])
