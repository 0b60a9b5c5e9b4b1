"""
Reading the main job's results back
===================================

Everything ``rsip reproduce`` writes can be read back: ``summary.json`` holds every number the
report quotes, the trajectories load as :class:`rsip.Trajectory` objects (validated), the studies
as their own result objects. This example reads ``out/`` when a run is there and otherwise runs
the ``fig5`` stage of the quick job into a temporary folder first.
"""

import json
import tempfile
from pathlib import Path

from rsip import Trajectory
from rsip.reproduce import reproduce

out = Path("out")
if not (out / "fig5_step_CP.npz").exists():
    out = Path(tempfile.mkdtemp())
    reproduce(out=out, quick=True, only=["fig5"])

summary = json.loads((out / "summary.json").read_text())
print("stages:", summary["stages"])
print("Fig. 5 step on CP snaps at", summary["fig5"]["step/CP"]["snap_times"], "s")

traj = Trajectory.load(out / "fig5_step_CP.npz")
print(traj.meta.get("model"), traj.q.shape)
fig = traj.plot()
