"""Stage "report": the summary table, ``report.json``, plots and ``report.html``.

Plots (matplotlib, imported only here): residuals before/after per dataset, each residual
axis against each motor with ±3σ and the outliers left out marked, parameter corrections
with 1σ error bars (in units of each parameter's tolerance), and the fingertip uncertainty
over the workspace in the flexion plane.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from spfinger.calib.noise import outlier_text
from spfinger.kinematics.fileio import atomic_open, atomic_write_text

__all__ = ["summary_table", "write_report"]


def _mm(x: float | None) -> str:
    return "   -  " if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:6.3f}"


def summary_table(summary: dict[str, Any]) -> str:
    """The human-readable before/after table (mm)."""
    ident = summary["identifiability"]
    cv = summary.get("crossval")
    ext = summary.get("validation")
    lines = ["                      train RMS   max | held-out RMS   max  (mm, residual norm)"]
    names = {"nominal": "nominal", "registration_only": "registration only",
             "calibrated": "calibrated"}
    for v, label in names.items():
        tr = summary["train"][v]
        src = ext["heldout"][v] if ext else (cv["heldout"][v] if cv else None)
        lines.append(f"  {label:18s}  {_mm(tr['rms'])} {_mm(tr['max'])} |     "
                     f"{_mm(src['rms'] if src else None)} {_mm(src['max'] if src else None)}")
    if ext or cv:
        where = "the external validation set" if ext else f"{cv['k']}-fold cross-validation"
        lines.append(f"  held-out figures from {where}")
    else:
        lines.append("  no held-out figures (no validation set, cross-validation off)")
    if ext or cv:
        s = ext or cv
        reached = s["heldout"]["calibrated"]["rms"]
        lines.append(f"  Cramér–Rao floor: held-out RMS {s['floor_heldout_rms']:.3f} mm "
                     f"(prediction alone {s['floor_prediction_rms']:.3f} mm); reached "
                     f"{reached:.3f} mm = {reached / s['floor_heldout_rms']:.2f}× the floor")
    fit = summary["fit"]
    lines.append(f"  identifiable: {len(summary['free'])} free ({ident['count']} well "
                 f"determined, rank {ident['rank']}); {len(ident['null_directions'])} null "
                 f"directions at nominal; condition number {ident['condition_number']:.1f}")
    noise = summary.get("noise") or {"datasets": [], "outliers": []}
    for d in noise["datasets"]:
        unit = "px" if d["source"] in {x["path"] for x in summary["datasets"]
                                       if x["kind"] != "3d"} else "mm"
        sig = ", ".join(f"{v:.4g}" for v in d["sigma"])
        how = {"stated": "as stated", "estimated": "estimated from the residuals"}.get(
            d["from"], d["from"])
        axes = " (per axis)" if d["per_axis"] else ""
        lines.append(f"  σ {Path(d['source']).name}: {sig} {unit}{axes} — {how}, "
                     f"{d['redundancy']:.0f} degrees of freedom")
    if noise["outliers"]:
        rows = ", ".join(outlier_text(o, with_file=False) for o in noise["outliers"][:12])
        more = len(noise["outliers"]) - 12
        lines.append(f"  outliers left out: {len(noise['outliers'])}: {rows}"
                     + (f" and {more} more" if more > 0 else ""))
    lines.append(f"  noise check s/σ = {fit['noise_ratio']:.2f} (1 = σ and the model explain "
                 f"the residuals); fitted points beyond 3σ: {len(fit['outliers'])}")
    lines += _axes_lines(summary.get("axes"))
    bl = summary.get("backlash")
    if bl:
        v, e = bl["values"], bl["std"]
        lines.append(f"  backlash: m1 {v[0]:.4f} ± {e[0]:.4f} rad ({math.degrees(v[0]):.2f}°), "
                     f"m2 {v[1]:.3f} ± {e[1]:.3f} mm, m3 {v[2]:.3f} ± {e[2]:.3f} mm "
                     f"({bl['identified_from']})")
    hall = summary.get("hall")
    if hall:
        period = math.degrees(hall["period"])
        lines.append(f"  Hall interpolation error (m1, period {period:.2f}°): "
                     f"amplitude {hall['amplitude'] * 1000:.2f} mrad (sin {hall['sin'] * 1000:.2f}"
                     f" ± {hall['std'][0] * 1000:.2f}, cos {hall['cos'] * 1000:.2f} ± "
                     f"{hall['std'][1] * 1000:.2f} mrad)")
    for w in fit.get("warnings", []):
        lines.append(f"  WARNING: {w}")
    ws = summary["workspace"]
    mk = summary.get("marker")
    if mk:
        lines.append(f"  predicted σ over the workspace: the marker (measured point) median "
                     f"{ws['tip_sigma_median_mm']:.3f} mm, max {ws['tip_sigma_max_mm']:.3f} "
                     f"mm; the fingertip, with the marker's placement (±"
                     f"{mk['tolerance_mm']:g} mm a coordinate), median "
                     f"{mk['tip_sigma_median_mm']:.3f} mm, max {mk['tip_sigma_max_mm']:.3f} mm")
        for w in mk.get("warnings", []):
            lines.append(f"  WARNING: {w}")
    else:
        lines.append(f"  predicted fingertip σ over the workspace: median "
                     f"{ws['tip_sigma_median_mm']:.3f} mm, max {ws['tip_sigma_max_mm']:.3f} mm")
    if summary.get("correlations"):
        top = summary["correlations"][:3]
        lines.append("  correlations > 0.9: " + ", ".join(
            f"{c['a']}~{c['b']} ({c['rho']:+.2f})" for c in top)
            + (f" (+{len(summary['correlations']) - 3} more)"
               if len(summary["correlations"]) > 3 else ""))
    return "\n".join(lines)


def _axes_lines(axes: dict[str, Any] | None) -> list[str]:
    """The axes stage: the decision, its Bayes factor, and each tilted axis ± σ."""
    if not axes:
        return []
    bf = axes.get("log_bayes_factor")
    why = axes.get("note", "")
    if bf is not None:
        why += (f"; ln Bayes factor tilted:drawn {bf:+.1f}"
                f"{' (predicted, not fitted)' if axes.get('predicted') else ''}")
    out = [f"  joint axes: {'TILTED' if axes['tilted'] else 'as drawn'} ({why})"]
    if axes.get("tilts"):
        out.append("    " + ", ".join(f"{t['joint']} {t['tilt_deg']:.2f}° ± {t['sigma_deg']:.2f}°"
                                      for t in axes["tilts"]))
    ch = axes.get("tip_change_mm")
    if ch:
        out.append(f"    the tilts move the predicted fingertip by {ch['rms']:.3f} mm RMS "
                   f"(max {ch['max']:.3f} mm) over the workspace against the drawn axes' fit")
    return out


def write_report(result: Any, directory: str | Path, *, plots: bool = True) -> list[Path]:
    """Write ``report.json``, ``summary.txt``, the plots and ``report.html`` (the page a
    person opens: everything inline) into ``directory``; return the files written."""
    from spfinger.calib.report_html import html_report

    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "report.json", out / "summary.txt"]
    atomic_write_text(files[0], json.dumps(result.summary, indent=2, default=float) + "\n")
    atomic_write_text(files[1], summary_table(result.summary) + "\n")
    images: list[Path] = []
    if plots:   # matplotlib is imported only here
        images = _plots(result, out)
        files += images
    files.append(out / "report.html")
    atomic_write_text(files[-1], html_report(result, images))
    return files


def _save(fig: Any, path: Path) -> Path:
    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, format="png", dpi=100)
    return path


def _residual_grids(result: Any, out: Path, plt: Any) -> list[Path]:
    """Per dataset: each residual axis against each motor, with ±3σ and the outliers that
    were left out marked (they are predicted, not fitted)."""
    pb, z = result.problem, result.fit.z
    files = []
    left = {(o["dataset"], o["row"]) for o in result.summary["noise"]["outliers"]}
    for k, ds in enumerate(result.datasets or [b.dataset for b in pb.blocks]):
        b = pb.blocks[k]
        M, _ = pb.joint_side(z, ds)
        r = pb.residuals_mm(z, b, M, ds.points)
        mm = b.model.mm_per_unit(z[b.cols])
        sig = np.median(b.sigma, axis=0) * mm
        out_rows = np.array([(ds.source, int(n)) in left for n in ds.row_numbers()])
        axes_names = ("x", "y", "z") if b.model.dim == 3 else ("u", "v")
        fig, axes = plt.subplots(b.model.dim, 3, figsize=(11, 2.6 * b.model.dim),
                                 squeeze=False, sharey="row")
        for i, an in enumerate(axes_names):
            for j, mn in enumerate(("m1 (rad)", "m2 (mm)", "m3 (mm)")):
                ax = axes[i, j]
                ax.plot(ds.motors[~out_rows, j], r[~out_rows, i], ".", ms=3,
                        color="tab:blue", label="fitted")
                if out_rows.any():
                    ax.plot(ds.motors[out_rows, j], r[out_rows, i], "x", ms=6,
                            color="tab:red", label="left out")
                for sgn in (-3, 3):
                    ax.axhline(sgn * sig[i], color="0.5", lw=0.8, ls="--")
                ax.axhline(0, color="k", lw=0.5)
                if i == b.model.dim - 1:
                    ax.set_xlabel(mn)
                if j == 0:
                    ax.set_ylabel(f"residual {an} (mm)")
        axes[0, 0].legend(fontsize=7)
        fig.suptitle(f"{Path(ds.source).name}: calibrated residuals, ±3σ (σ "
                     f"{', '.join(f'{v:.3g}' for v in sig)} mm)", fontsize=9)
        fig.tight_layout()
        files.append(_save(fig, out / f"residuals_by_motor_{k + 1}.png"))
        plt.close(fig)
    return files


def _plots(result: Any, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from spfinger.calib.uncertainty import tip_sigma
    from spfinger.calib.validate import fit_variants

    pb, z = result.problem, result.fit.z
    files = []
    variants = fit_variants(pb, z)
    nb = len(pb.blocks)
    fig, axes = plt.subplots(1, nb, figsize=(6 * nb, 4), squeeze=False)
    for i, ax in enumerate(axes[0]):
        for v, col in (("registration_only", "tab:red"), ("calibrated", "tab:green")):
            p, zz = variants[v]
            r = np.linalg.norm(p.residuals_mm(zz, p.blocks[i]), axis=1)
            ax.plot(np.arange(1, r.size + 1), r, "o-", ms=3, color=col,
                    label=f"{v.replace('_', ' ')}: RMS {np.sqrt(np.mean(r**2)):.3f} mm")
        ax.set_xlabel("data row")
        ax.set_ylabel("residual norm (mm)")
        ax.set_title(Path(pb.blocks[i].dataset.source).name)
        ax.set_yscale("log")
        ax.legend(fontsize=8)
    fig.tight_layout()
    files.append(_save(fig, out / "residuals.png"))
    plt.close(fig)

    files += _residual_grids(result, out, plt)

    corr = result.summary["corrections"]
    fig, ax = plt.subplots(figsize=(max(8, 0.3 * len(corr)), 4))
    x = np.arange(len(corr))
    c = np.array([d["correction"] / d["prior_sigma"] for d in corr])
    e = np.array([d["std"] / d["prior_sigma"] for d in corr])
    ax.bar(x, c, yerr=e, capsize=2, color="tab:blue")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xticks(x, [d["name"] for d in corr], rotation=90, fontsize=7)
    ax.set_ylabel("correction / tolerance (±1σ)")
    ax.set_title("Parameter corrections (nominal → calibrated)")
    fig.tight_layout()
    files.append(_save(fig, out / "corrections.png"))
    plt.close(fig)

    lim = pb.nominal.limits
    n = 40
    m2, m3 = np.meshgrid(np.linspace(*lim[1], n), np.linspace(*lim[2], n), indexing="ij")
    M = np.stack([np.full(m2.size, pb.nominal.offsets[0]), m2.ravel(), m3.ravel()], 1)
    ev = pb.model_at(z).evaluate(M, on_fail="mask")
    M = M[ev.failed_loop == 0]      # the map covers where the calibrated finger closes
    X = ev.tip[ev.failed_loop == 0]
    s = tip_sigma(pb, z, result.uncertainty.cov, pb.blocks[0], M)
    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    sc = ax.scatter(X[:, 1], X[:, 2], c=s, s=8, cmap="viridis")
    fig.colorbar(sc, ax=ax, label="predicted fingertip σ (mm)")
    ax.set_xlabel("y (mm, base)")
    ax.set_ylabel("z (mm, base)")
    ax.set_aspect("equal")
    ax.set_title("Fingertip uncertainty, flexion plane")
    fig.tight_layout()
    files.append(_save(fig, out / "uncertainty_map.png"))
    plt.close(fig)
    return files
