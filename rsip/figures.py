"""Figures: one function per paper figure, each returning ``(fig, data)``; saving helpers."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

from rsip.io import atomic_path  # noqa: E402

__all__ = ["save_figure"]


def save_figure(fig, stem: str | Path, *, formats=("png", "pdf"), dpi: int = 200) -> list[Path]:
    """Save ``fig`` as ``stem.png`` and ``stem.pdf`` atomically; closes it."""
    import matplotlib.pyplot as plt

    paths = []
    for fmt in formats:
        path = Path(f"{stem}.{fmt}")
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format=fmt, dpi=dpi)
        paths.append(path)
    plt.close(fig)
    return paths


# --- shared styling -----------------------------------------------------------------------------
MODEL_COLORS = {"CP": "#1f77b4", "SP": "#ff7f0e", "chain": "#2ca02c", "elastica": "#7f7f7f"}
PAYLOAD_CMAP = "viridis"


def _plt():
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 8, "axes.titlesize": 8, "axes.labelsize": 8, "legend.fontsize": 7,
                         "xtick.labelsize": 7, "ytick.labelsize": 7, "lines.linewidth": 1.1})
    return plt


def _stability_segments(ax, x, y, stable, *, color, label=None):
    """Solid where stable, dashed where unstable; breaks at jumps larger than pi (wrapping)."""
    import numpy as np

    x = np.asarray(x)
    y = np.asarray(y)
    stable = np.asarray(stable, dtype=bool)
    cut = np.flatnonzero((np.abs(np.diff(x)) > 1.0) | (np.diff(stable.astype(int)) != 0)) + 1
    first = {True: True, False: True}
    for seg in np.split(np.arange(len(x)), cut):
        if len(seg) < 2:
            continue
        st = bool(stable[seg[0]])
        lab = None
        if label is not None and first[st]:
            lab = f"{label} ({'stable' if st else 'unstable'})"
            first[st] = False
        ax.plot(x[seg], y[seg], "-" if st else "--", color=color, alpha=1.0 if st else 0.7, label=lab)


def fig4_zero_dynamics(maps: dict, *, critical: dict):
    """Fig. 4: ``theta_0`` of the zero-dynamics equilibria vs ``theta_rd`` for several payloads.

    Args:
      maps: ``{dm: EquilibriumMap}`` (zero-dynamics problem).
      critical: ``{label: {dm: theta_rd*}}`` blue-sky angles to mark (e.g. CP, chain, elastica).
    Returns ``(fig, data)``.
    """
    import numpy as np

    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(7.0, 2.8), constrained_layout=True)
    cmap = plt.get_cmap(PAYLOAD_CMAP)
    dms = sorted(maps)
    data = {}
    for j, dm in enumerate(dms):
        color = cmap(j / max(1, len(dms) - 1) * 0.85)
        for b in maps[dm].branches:
            th = b.value
            for ax, k in ((axes[0], 1), (axes[1], 2)):
                _stability_segments(ax, th, b.q[:, k], b.stable, color=color,
                                    label=(f"$\\Delta m$ = {dm:g} kg" if (k == 1 and b is maps[dm].branches[0]) else None))
            data[f"dm{dm:g}_branch{len(data)}"] = np.column_stack([th, b.q[:, 1:], b.stable])
    marks = {"CP": "o", "SP": "s", "chain": "^", "elastica": "x"}
    for label, per_dm in critical.items():
        for dm, th in per_dm.items():
            for ax in axes:
                for sgn in (-1, 1):
                    ax.axvline(sgn * th, color=MODEL_COLORS.get(label, "k"), lw=0.5, ls=":", alpha=0.6)
            # markers in (data x, axes y): a row per model along the bottom edge
            row = list(critical).index(label)
            axes[0].plot([th], [0.04 + 0.06 * row], marks.get(label, "o"), color=MODEL_COLORS.get(label, "k"),
                         ms=4, transform=axes[0].get_xaxis_transform(),
                         label=f"$\\theta_{{rd}}^*$ {label}" if dm == min(per_dm) else None)
    for ax, nm in zip(axes, ("$\\theta_0$ [rad]", "$\\theta_1$ [rad]")):
        ax.set(xlabel="$\\theta_{rd}$ [rad]", ylabel=nm, xlim=(-np.pi, np.pi))
        ax.set_xticks([-np.pi, -np.pi / 2, 0, np.pi / 2, np.pi], ["$-\\pi$", "$-\\pi/2$", "0", "$\\pi/2$", "$\\pi$"])
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper left", ncol=1, frameon=False)
    axes[0].set_title("zero-dynamics equilibria (solid: stable, dashed: unstable)")
    return fig, data


def fig5_closed_loop(runs: dict, *, finals: dict):
    """Fig. 5: closed-loop ``q(t)`` for the arctan and step references, CP vs SP vs chain, and the
    final shapes.

    Args:
      runs: ``{(reference, model_label): Trajectory}``.
      finals: ``{(reference, model_label): backbone (ns, 2)}`` at the end of each run.
    """
    import numpy as np

    plt = _plt()
    refs = sorted({r for r, _ in runs})
    fig, axes = plt.subplots(len(refs), 4, figsize=(9.0, 2.3 * len(refs)), constrained_layout=True,
                             gridspec_kw={"width_ratios": [1, 1, 1, 0.8]}, squeeze=False)
    names = ["$\\theta_r$ [rad]", "$\\theta_0$ [rad]", "$\\theta_1$ [rad]"]
    data = {}
    for i, ref in enumerate(refs):
        for (r, lab), tr in runs.items():
            if r != ref:
                continue
            c = MODEL_COLORS.get(lab, "k")
            for k in range(3):
                axes[i, k].plot(tr.t, tr.q[:, k], color=c, label=lab, lw=1.0 if lab != "chain" else 0.9,
                                ls="-" if lab != "SP" else "--")
            data[f"{ref}_{lab}"] = np.column_stack([tr.t, tr.q])
            bb = finals[(r, lab)]
            axes[i, 3].plot(bb[:, 0], bb[:, 1], color=c, lw=2, ls="-" if lab != "SP" else "--", label=lab)
            axes[i, 3].plot(bb[-1, 0], bb[-1, 1], "o", color=c, ms=4)
        for k in range(3):
            axes[i, k].set(xlabel="t [s]", ylabel=names[k])
            axes[i, k].grid(alpha=0.3)
        axes[i, 0].set_title(f"{ref} reference")
        axes[i, 0].legend(frameon=False)
        ax = axes[i, 3]
        ax.plot([0], [0], "ks", ms=5)
        ax.set(xlabel="x [m]", ylabel="y [m]", aspect="equal", xlim=(-1.1, 1.1), ylim=(-1.1, 1.1),
               title="final shapes")
        ax.grid(alpha=0.3)
    return fig, data


def fig6_pick_place(results: dict, *, snapshots: dict, events: dict):
    """Fig. 6: pick-and-place snapshots (pick, snap, place) and ``q(t)``.

    Args:
      results: ``{model_label: Trajectory}``.
      snapshots: ``{label: [(t, backbone (ns, 2), tip (2,))]}`` for the first model.
      events: ``{'pick': (x, y), 'place': (x, y), 't_act': t, 'snap': t}``.
    """
    import numpy as np

    plt = _plt()
    fig = plt.figure(figsize=(8.0, 4.4), constrained_layout=True)
    gs = fig.add_gridspec(2, 3)
    snaps = next(iter(snapshots.values()))
    titles = ["(a) pick", "(b) snap", "(c) place"]
    for j, (t, bb, tip) in enumerate(snaps[:3]):
        ax = fig.add_subplot(gs[0, j])
        ax.plot(bb[:, 0], bb[:, 1], color=MODEL_COLORS["CP"], lw=2.5)
        ax.plot([0], [0], "ks", ms=5)
        ax.plot(*events["pick"], "o", mfc="none", mec="r", ms=8)
        ax.plot(*events["place"], "o", mfc="none", mec="purple", ms=8)
        carried = j == 1 or (j == 2 and False)
        ax.plot(*tip, "o", color="r" if j >= 1 else "k", ms=6 if carried else 4)
        ax.set(aspect="equal", xlim=(-1.1, 1.1), ylim=(-1.1, 1.1), title=f"{titles[j]}, t = {t:.1f} s",
               xlabel="x [m]", ylabel="y [m]" if j == 0 else None)
        ax.grid(alpha=0.3)
    ax = fig.add_subplot(gs[1, :])
    data = {}
    for lab, tr in results.items():
        c = MODEL_COLORS.get(lab, "k")
        for k, ls, nm in zip(range(3), ("-", "--", ":"), ("\\theta_r", "\\theta_0", "\\theta_1")):
            ax.plot(tr.t, tr.q[:, k], ls, color=c, label=f"{lab} ${nm}$")
        data[lab] = np.column_stack([tr.t, tr.q, tr.dm])
    for key, c in (("t_act", "gray"), ("snap", "r")):
        if events.get(key) is not None and np.isfinite(events[key]):
            ax.axvline(events[key], color=c, lw=0.8, ls="-.", label=key)
    ax.set(xlabel="t [s]", ylabel="q [rad]", title="(d) coordinates (chain: fitted affine-curvature coordinates)")
    ax.legend(ncol=4, frameon=False)
    ax.grid(alpha=0.3)
    return fig, data


def fig7_phase_space(traj, maps: dict, *, m_obj: float, label: str = "CP"):
    """Fig. 7: the pick-and-place run in ``(theta_r, theta_0)`` over the zero-dynamics equilibria
    for ``dm = 0`` and ``dm = m_obj``."""
    import numpy as np

    plt = _plt()
    fig, ax = plt.subplots(figsize=(4.6, 3.4), constrained_layout=True)
    for dm, color in ((0.0, "#9ecae1"), (m_obj, "#fdae6b")):
        for b in maps[dm].branches:
            _stability_segments(ax, b.value, b.q[:, 1], b.stable, color=color,
                                label=f"equilibria $\\Delta m$ = {dm:g}" if b is maps[dm].branches[0] else None)
    th = np.angle(np.exp(1j * traj.q[:, 0]))
    ax.plot(th, traj.q[:, 1], color=MODEL_COLORS.get(label, "k"), lw=0.9, label=f"{label} run")
    ax.plot(th[0], traj.q[0, 1], "o", color="green", ms=6, label="$q(0)$")
    ax.plot(th[-1], traj.q[-1, 1], "^", color="purple", ms=6, label="$q(t_f)$")
    ax.set(xlabel="$\\theta_r$ [rad]", ylabel="$\\theta_0$ [rad]", xlim=(-np.pi, np.pi))
    ax.grid(alpha=0.3)
    ax.legend(frameon=False, loc="best")
    return fig, {"run": np.column_stack([traj.t, traj.q])}


def convergence_plot(rows: list[dict]):
    """Chain statics vs the exact elastica: tip error vs number of links, with the affine-curvature
    (CP) error at the same base angle for comparison. ``rows``: dicts with ``theta_rd, n, err, cp_err``."""
    import numpy as np

    plt = _plt()
    fig, ax = plt.subplots(figsize=(4.0, 3.0), constrained_layout=True)
    thetas = sorted({r["theta_rd"] for r in rows})
    data = {}
    for j, th in enumerate(thetas):
        rr = [r for r in rows if r["theta_rd"] == th]
        n = np.array([r["n"] for r in rr])
        e = np.array([r["err"] for r in rr])
        c = f"C{j}"
        ax.loglog(n, e, "o-", color=c, label=f"chain, $\\theta_{{rd}}$ = {th:g}")
        ax.axhline(rr[0]["cp_err"], color=c, ls="--", lw=0.8, label=f"CP (affine), $\\theta_{{rd}}$ = {th:g}")
        data[f"theta{th:g}"] = np.column_stack([n, e])
    n = np.array(sorted({r["n"] for r in rows}), dtype=float)
    ref = [r for r in rows if r["theta_rd"] == thetas[0]]
    ax.loglog(n, ref[0]["err"] * (n / n[0]) ** -2, "k:", lw=0.8, label="$O(N^{-2})$")
    ax.set(xlabel="links N", ylabel="tip error vs elastica [m]", title="statics: chain and CP vs exact elastica")
    ax.legend(frameon=False, fontsize=6)
    ax.grid(alpha=0.3, which="both")
    return fig, data


def save_data(data: dict, path) -> Path:
    """Write a figure's data arrays to ``.npz`` atomically."""
    import numpy as np

    path = Path(path)
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez_compressed(tmp, **{k: np.asarray(v) for k, v in data.items()})
    return path
