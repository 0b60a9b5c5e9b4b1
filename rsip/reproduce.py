"""The main job: reproduce the paper's results into an output folder."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["reproduce"]


def _log(t0: float, msg: str) -> None:
    print(f"[{time.perf_counter() - t0:7.1f} s] {msg}", file=sys.stderr, flush=True)


def reproduce(*, out: Path, quick: bool = False, json_summary: bool = False) -> dict:
    """Run the experiments and write figures, data and a summary into ``out``."""
    from rsip.figures import save_figure
    from rsip.io import atomic_write_text
    from rsip.models.cp import CurvatureModel
    from rsip.params import Params
    from rsip.simulate import simulate

    t0 = time.perf_counter()
    out = Path(out)
    summary: dict = {}
    _log(t0, "open-loop CP run (rod released from theta_r = 0.3 rad at rest, tau = 0)")
    model = CurvatureModel(Params())
    x0 = np.zeros(2 * model.nq)
    x0[0] = 0.3
    traj = simulate(model, t_final=5.0 if quick else 10.0, x0=x0)
    traj.save(out / "open_loop_cp.npz")
    save_figure(traj.plot(), out / "open_loop_cp")
    summary["open_loop_cp"] = {"q_final": traj.q[-1].tolist(), "wall_s": traj.meta["wall_s"]}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    _log(t0, f"done; wrote {out}")
    if json_summary:
        print(json.dumps(summary))
    return summary
