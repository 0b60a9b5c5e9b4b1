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
