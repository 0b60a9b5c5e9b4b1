"""Summary plots of a sweep: ``plots/<axis>.png``, per axis each numeric recorded quantity against
it (every run a dot, the mean over the other axes a line; one line per value of a second axis
with few values)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from rsip.io import atomic_path
from rsip.sweep.spec import RECORDERS, SweepSpec

__all__: list[str] = []


# =============================================================================================
# Summary plots
# =============================================================================================
def _numeric(v) -> float | None:
    if isinstance(v, bool):
        return float(v)
    if isinstance(v, (int, float)):
        return float(v)
    return None


def _plot_axes(spec: SweepSpec, rows: list[dict], folder: Path) -> list[Path]:
    """One PNG per axis: each numeric recorded quantity (and the ok fraction if some runs failed)
    against the axis."""
    from matplotlib.figure import Figure

    folder.mkdir(parents=True, exist_ok=True)
    quantities = [q for q in spec.record if any(_numeric(r.get(q)) is not None for r in rows)]
    extra = any(r["status"] != "ok" for r in rows)
    panels = quantities + (["ok fraction"] if extra else [])
    if not panels:
        return []
    paths = []
    for ax_spec in spec.axes:
        name = ax_spec.name
        cats = list(ax_spec.values)
        numeric_axis = all(_numeric(v) is not None for v in cats)

        def xs_of(v, cats=cats, numeric_axis=numeric_axis):
            return float(v) if numeric_axis else float(cats.index(v) if v in cats else -1)

        # a second axis with few values (not zipped with this one) splits the lines
        others = [a for a in spec.axes if a.name != name and (a.group is None or a.group != ax_spec.group)
                  and 1 < len(set(map(_key, a.values))) <= 8]
        split = others[0] if len(others) == 1 else None
        ncol = min(3, len(panels))
        nrow = math.ceil(len(panels) / ncol)
        fig = Figure(figsize=(4.2 * ncol, 3.2 * nrow), constrained_layout=True)
        axs = fig.subplots(nrow, ncol, squeeze=False).ravel()
        for pan, ax in zip(panels, axs):
            def get(r, q=pan):
                return (1.0 if r["status"] == "ok" else 0.0) if q == "ok fraction" else _numeric(r.get(q))
            pts = [(xs_of(r[name]), get(r), r.get(split.name) if split else None) for r in rows]
            pts = [p for p in pts if p[1] is not None]
            if not pts:
                continue
            x = np.array([p[0] for p in pts])
            y = np.array([p[1] for p in pts])
            ax.plot(x, y, ".", ms=3, alpha=0.35, color="0.4")
            series = [(None, np.ones(len(pts), bool))]
            if split is not None:
                series = [(v, np.array([_key(p[2]) == _key(v) for p in pts])) for v in split.values]
            for label, mask in series:
                if not mask.any():
                    continue
                ux = np.unique(x[mask])
                if len(ux) < len(x[mask]) or split is not None or ax_spec.kind != "random":
                    my = [np.nanmean(y[mask][x[mask] == u]) if np.any(np.isfinite(y[mask][x[mask] == u]))
                          else np.nan for u in ux]
                    ax.plot(ux, my, ".-" if len(ux) <= 30 else "-", lw=1.2, ms=4, label=None if label is None else f"{split.name} = {label}")
            unit = RECORDERS[pan].unit if pan in RECORDERS else ""
            ax.set(xlabel=name, ylabel=f"{pan} [{unit}]" if unit else pan)
            if ax_spec.kind == "grid" and numeric_axis and len(cats) > 2:
                vals = np.asarray(cats, float)
                if np.all(vals > 0) and np.allclose(np.diff(np.log(vals)), np.log(vals[1] / vals[0])) \
                        and not np.allclose(np.diff(vals), vals[1] - vals[0]):
                    ax.set_xscale("log")
            if not numeric_axis:
                ax.set_xticks(range(len(cats)), [str(c) for c in cats])
            if split is not None:
                ax.legend(fontsize=7)
        for ax in axs[len(panels):]:
            ax.set_visible(False)
        fig.suptitle(f"{spec.name}: against {name} ({len(rows)} runs)")
        path = folder / f"{_safe(name)}.png"
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, format="png", dpi=110)
        paths.append(path)
    return paths


def _key(v):
    return tuple(v) if isinstance(v, list) else v


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name)


