"""Render the front page's picture, docs/_static/rsip.png, from the main job's stored trajectories.

The Fig. 5 step on CP and on the MuJoCo chain, side by side, during the snap (off-screen, EGL)::

    rsip reproduce --quick --only fig5 --out /tmp/fig5
    python docs/_static/make_front_picture.py /tmp/fig5
"""

import sys
from pathlib import Path

from rsip.render import load_trajectory, save_frames, track_from_trajectory

out = Path(sys.argv[1] if len(sys.argv) > 1 else "out")
tracks = [track_from_trajectory(load_trajectory(out / f"fig5_step_{kind}.npz")) for kind in ("CP", "chain")]
save_frames(tracks, [17.5], [Path(__file__).with_name("rsip.png")], width=960, height=420,
            title="Fig. 5 step: the snap, CP and the MuJoCo chain")
