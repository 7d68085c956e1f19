"""Regenerate the figures of docs/kinematics.md: ``python docs/make_figures.py``."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from spfinger.kinematics import FingerModel, nominal_params

HERE = Path(__file__).parent / "img"


def linkage_points(model: FingerModel, m: np.ndarray) -> dict[str, np.ndarray]:
    """Every joint centre in the base frame at motors m (for drawing)."""
    from spfinger.kinematics import _loops as L

    q1, q2, q3, q4, b = model.joints_from_motors(m)
    g = model.params.vectors
    o = model.params.offsets

    def R(v, *rots):
        out = np.asarray(v, float)[None, :]
        for axis, a in reversed(rots):
            f = L.rot_x if axis == "x" else L.rot_y
            out = f(np.array([np.cos(a)]), np.array([np.sin(a)]), out)
        return out[0]

    A = R(g["OA"], ("y", q1), ("x", q2))
    pts = {
        "O": np.zeros(3), "A": A,
        "B": A + R(g["AB"], ("y", q1), ("x", q2), ("x", b)),
        "C": A + R(g["AC"], ("y", q1), ("x", q2), ("x", b)),
        "D": R(g["OD"], ("y", q1), ("x", q2)),
        "E": R(g["OD"] + g["DE"], ("y", q1), ("x", q2)),
        "F": R(g["OD"], ("y", q1), ("x", q2)) + R(g["DF"], ("y", q1), ("x", q2), ("x", q3)),
        "G": R(g["OD"], ("y", q1), ("x", q2)) + R(g["DG"], ("y", q1), ("x", q2), ("x", q3)),
        "S2": g["P2"] + np.array([0, 0, m[1] - o[1]]),
        "S3": g["P3"] + np.array([0, 0, m[2] - o[2]]),
    }
    G = pts["G"]
    pts["H"] = G + R(g["GH"], ("y", q1), ("x", q2), ("x", q3), ("x", q4))
    pts["I"] = G + R(g["GI"], ("y", q1), ("x", q2), ("x", q3), ("x", q4))
    return pts


def draw_linkage(ax, pts, color, label=None):
    def seg(a, b, style="-", lw=2.0):
        ax.plot([pts[a][1], pts[b][1]], [pts[a][2], pts[b][2]], style, color=color, lw=lw)

    for a, b in (("O", "D"), ("D", "G"), ("G", "I"), ("O", "A")):
        seg(a, b, lw=3.0)
    for a, b in (("A", "B"), ("A", "C"), ("B", "C"), ("D", "E"), ("D", "F"), ("G", "H")):
        seg(a, b, lw=1.5)
    for a, b in (("S2", "A"), ("S3", "B"), ("C", "F"), ("E", "H")):
        seg(a, b, "--", lw=1.0)
    ax.plot(pts["I"][1], pts["I"][2], "o", color=color, label=label)


def main() -> None:
    HERE.mkdir(parents=True, exist_ok=True)
    model = FingerModel(nominal_params())
    lim = model.params.limits
    n = 60
    m2, m3 = np.meshgrid(np.linspace(*lim[1], n), np.linspace(*lim[2], n), indexing="ij")
    M = np.stack([np.zeros(m2.size), m2.ravel(), m3.ravel()], 1)
    X = model.tip_from_motors(M)
    fig, ax = plt.subplots(figsize=(6, 6.5))
    ax.scatter(X[:, 1], X[:, 2], s=2, c=np.degrees(model.joints_from_motors(M)[:, 2]),
               cmap="viridis")
    for m, col in (([0, 0, 0], "k"), ([0, -9.0, -6.0], "tab:red"),
                   ([0, lim[1, 0], lim[2, 0]], "tab:blue")):
        draw_linkage(ax, linkage_points(model, np.array(m, float)), col,
                     label=f"m = {m[1]:.1f}, {m[2]:.1f} mm")
    ax.set_xlabel("y (mm)")
    ax.set_ylabel("z (mm)")
    ax.set_aspect("equal")
    ax.set_title("Flexion plane (q1 = 0): fingertip workspace, colour = PIP q3")
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    fig.savefig(HERE / "workspace_flexion.png", dpi=110)
    plt.close(fig)

    rng = np.random.default_rng(0)
    M = lim[:, 0] + rng.random((20000, 3)) * (lim[:, 1] - lim[:, 0])
    X = model.tip_from_motors(M)
    fig, axs = plt.subplots(1, 2, figsize=(10, 5))
    axs[0].scatter(X[:, 0], X[:, 2], s=1, c=X[:, 1], cmap="coolwarm")
    axs[0].set_xlabel("x (mm)")
    axs[0].set_ylabel("z (mm)")
    axs[0].set_aspect("equal")
    axs[0].set_title("Abduction view (along y), colour = y")
    _, cond = model.singularity(M)
    sv = np.clip(cond, 1, 1e3)
    ok = model.joints_from_motors(M)[:, 2] > np.radians(20)
    axs[1].scatter(X[ok, 1], X[ok, 2], s=1, c=np.log10(sv[ok]), cmap="magma_r")
    axs[1].set_xlabel("y (mm)")
    axs[1].set_ylabel("z (mm)")
    axs[1].set_aspect("equal")
    axs[1].set_title("log10 cond(J), q3 ≥ 20°")
    fig.tight_layout()
    fig.savefig(HERE / "workspace_abduction.png", dpi=110)
    plt.close(fig)
    print(f"wrote figures to {HERE}")


if __name__ == "__main__":
    main()
