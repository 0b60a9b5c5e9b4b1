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


def _term_label(term: str) -> str:
    """``"qdd (compiled)"`` -> a two-line axis label; ``M``/``G``/``C`` as they are."""
    if term.startswith("qdd (") and term.endswith(")"):
        return f"$\\ddot q$\n{term[5:-1]}"
    return f"${term}$"


def fig3b_cost(cost, *, paper_ratios: dict | None = None, paper_note: str = ""):
    """Fig. 3(b): cost of one evaluation per model and term, and each model's ratio to the first.

    Args:
      cost: :class:`rsip.analysis.CostTable` (``seconds (k, nterms)``; NaN where not timed, e.g.
        ``qdd (compiled)`` of a model without a kernel).
      paper_ratios: ``{label: {term: ratio}}``: the paper's ratios to the first model, drawn as
        stars beside rsip's bars (the paper's Fig. 3(b) is MATLAB, so only ratios compare).
      paper_note: legend text for those stars.
    Returns ``(fig, data)``.
    """
    import numpy as np

    plt = _plt()
    fig, (ax, axr) = plt.subplots(1, 2, figsize=(8.0, 3.0), constrained_layout=True,
                                  gridspec_kw={"width_ratios": [1.5, 1]})
    k = len(cost.labels)
    x = np.arange(len(cost.terms))
    w = 0.8 / k
    us = 1e6 * np.asarray(cost.seconds, dtype=float)
    for i, lab in enumerate(cost.labels):
        xi = x + (i - (k - 1) / 2) * w
        ok = np.isfinite(us[i])
        ax.bar(xi[ok], us[i, ok], w, color=f"C{i}", label=lab)
        for xx, v in zip(xi[ok], us[i, ok]):
            ax.text(xx, v * 1.08, f"{v:.0f}" if v >= 100 else f"{v:.3g}", ha="center", va="bottom", fontsize=5.5,
                    rotation=90)
        for xx in xi[~ok]:  # e.g. the closed form's forward dynamics (it integrates the quadrature route)
            ax.text(xx, 0.02, "not timed", transform=ax.get_xaxis_transform(), ha="center", va="bottom",
                    fontsize=5, rotation=90, color="0.4")
    ax.set_yscale("log")
    ax.set_ylim(top=np.nanmax(us) * 8.0)
    ax.set_xticks(x, [_term_label(t) for t in cost.terms])
    ax.set(ylabel="time per call [$\\mu$s]", title="one configuration per call (numpy terms; $\\ddot q$ by engine)")
    ax.legend(frameon=False, loc="upper left", ncol=k)
    ax.grid(alpha=0.3, axis="y")
    ratio = np.asarray(cost.ratio, dtype=float)
    others = list(range(1, k))
    w2 = 0.8 / max(1, len(others))
    starred = False
    for n, i in enumerate(others):
        xi = x + (n - (len(others) - 1) / 2) * w2
        ok = np.isfinite(ratio[i])
        axr.bar(xi[ok], ratio[i, ok], w2, color=f"C{i}", label=f"{cost.labels[i]} / {cost.labels[0]}")
        for term, val in (paper_ratios or {}).get(cost.labels[i], {}).items():
            if term in cost.terms:
                j = cost.terms.index(term)
                axr.plot(xi[j], val, "*", color="k", ms=7, zorder=5,
                         label=(paper_note or "paper") if not starred else None)
                axr.annotate(f"{val:.3g}", (xi[j], val), textcoords="offset points", xytext=(5, 2), fontsize=6)
                starred = True
    axr.axhline(1.0, color="k", lw=0.6)
    axr.set_xticks(x, [_term_label(t) for t in cost.terms])
    axr.set(ylabel=f"time / time of {cost.labels[0]}", title="ratios (rsip bars, paper stars)")
    top = np.nanmax(np.concatenate([ratio[1:].ravel(), [v for d in (paper_ratios or {}).values() for v in d.values()],
                                    [1.0]]))
    axr.set_ylim(0, top * 1.35)
    axr.legend(frameon=False, loc="upper left", fontsize=6)
    axr.grid(alpha=0.3, axis="y")
    data = {"seconds": np.asarray(cost.seconds, dtype=float), "ratio": ratio,
            "labels": np.array(cost.labels, dtype="U64"), "terms": np.array(cost.terms, dtype="U32")}
    return fig, data


FOLD_MARKERS = {"CP": {"marker": "o", "ms": 7, "mfc": "none", "mew": 1.3},
                "SP": {"marker": "s", "ms": 3, "mew": 0.0},
                "chain": {"marker": "^", "ms": 5, "mfc": "none", "mew": 1.1},
                "elastica": {"marker": "x", "ms": 5, "mew": 1.2}}


def fig4_zero_dynamics(maps: dict, *, critical: dict, folds: dict | None = None):
    """Fig. 4: ``theta_0`` and ``theta_1`` of the zero-dynamics equilibria vs ``theta_rd`` for
    several payloads, with each model's folds (blue-sky points) marked where they lie.

    Args:
      maps: ``{dm: EquilibriumMap}`` (zero-dynamics problem).
      critical: ``{label: {dm: theta_rd*}}`` blue-sky angles [rad] (e.g. CP, SP, chain, elastica).
      folds: ``{label: {dm: [(theta_rd, theta_0, theta_1), ...]}}``: the fold points in the
        axes' coordinates (CP coordinates; fitted ones for the chain and the elastica). A label of
        ``critical`` without fold points gets its ``+-theta_rd*`` marked on the bottom edge.
    Returns ``(fig, data)``; the legend sits below the axes, clear of the branches.
    """
    import numpy as np

    plt = _plt()
    folds = {} if folds is None else folds
    fig, axes = plt.subplots(1, 2, figsize=(7.0, 3.3), constrained_layout=True)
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
    for label, per_dm in critical.items():
        style = {**FOLD_MARKERS.get(label, {"marker": "o", "ms": 4}), "ls": "none",
                 "color": MODEL_COLORS.get(label, "k"), "zorder": 5}
        name = f"fold $\\theta_{{rd}}^*$, {label}"
        pts = [pt for dm in per_dm for pt in folds.get(label, {}).get(dm, ())]
        if pts:
            P = np.asarray(pts, dtype=float).reshape(-1, 3)
            axes[0].plot(P[:, 0], P[:, 1], label=name, **style)
            axes[1].plot(P[:, 0], P[:, 2], **style)
            data[f"folds_{label}"] = P
        else:  # only the angle is known: mark it on the theta_rd axis
            th = np.array([v for v in per_dm.values() if np.isfinite(v)], dtype=float)
            x = np.concatenate([-th, th])
            for n, ax in enumerate(axes):
                ax.plot(x, np.full_like(x, 0.03), transform=ax.get_xaxis_transform(), clip_on=False,
                        label=name if n == 0 else None, **style)
    for ax, nm in zip(axes, ("$\\theta_0$ [rad]", "$\\theta_1$ [rad]")):
        ax.set(xlabel="$\\theta_{rd}$ [rad]", ylabel=nm, xlim=(-np.pi, np.pi))
        ax.set_xticks([-np.pi, -np.pi / 2, 0, np.pi / 2, np.pi], ["$-\\pi$", "$-\\pi/2$", "0", "$\\pi/2$", "$\\pi$"])
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=4, frameon=False)
    fig.suptitle("zero-dynamics equilibria (solid: stable, dashed: unstable) and their folds")
    return fig, data


def fig5_closed_loop(runs: dict, *, finals: dict, final_times: dict | None = None):
    """Fig. 5: closed-loop ``q(t)`` for the arctan and step references, CP vs SP vs chain, and the
    shapes at one time.

    Args:
      runs: ``{(reference, model_label): Trajectory}``.
      finals: ``{(reference, model_label): backbone (ns, 2)}`` [m], every model of a reference at
        the same time (see ``final_times``).
      final_times: ``{reference: t}`` [s], the time of that reference's shapes (stated in the
        panel title); without it the panel says "final shapes".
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
        t_shape = (final_times or {}).get(ref)
        for k in range(3):
            axes[i, k].set(xlabel="t [s]", ylabel=names[k])
            axes[i, k].grid(alpha=0.3)
            if t_shape is not None:
                axes[i, k].axvline(t_shape, color="0.5", lw=0.6, ls=":")
        axes[i, 0].set_title(f"{ref} reference")
        axes[i, 0].legend(frameon=False)
        ax = axes[i, 3]
        ax.plot([0], [0], "ks", ms=5)
        ax.set(xlabel="x [m]", ylabel="y [m]", aspect="equal", xlim=(-1.1, 1.1), ylim=(-1.1, 1.1),
               title="final shapes" if t_shape is None else f"shapes at t = {t_shape:g} s")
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
