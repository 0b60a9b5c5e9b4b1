"""
Off-screen video of CP and the chain side by side
=================================================

Simulate first, render afterwards: the stored trajectories of the Fig. 5 step on CP and on the
21-link chain are drawn by MuJoCo off-screen (EGL) into one mp4, the two robots side by side.
The page shows one frame of it.
"""

import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from rsip import CurvatureModel, Params, simulate
from rsip.control import CollocatedPFL
from rsip.mujoco import Chain
from rsip.references import step_reference
from rsip.render import read_video, render_tracks, track_from_trajectory

reference = step_reference(np.pi / 2, t_step=1.0)
cp, chain = CurvatureModel(Params()), Chain(Params(), n_links=21)
runs = [simulate(cp, t_final=4.5, controller=CollocatedPFL(cp, reference=reference, kp=10.0, kd=4.58)),
        chain.simulate(t_final=4.5, reference=reference, kp=10.0, kd=4.58)]
tracks = [track_from_trajectory(traj) for traj in runs]

video = Path(tempfile.mkdtemp()) / "step.mp4"
render_tracks(tracks, path=video, fps=10, width=640, height=320, t=np.arange(2.5, 4.5, 0.1))
frames = read_video(video)
print(video.name, frames.shape)

fig, ax = plt.subplots(figsize=(8, 4))
ax.imshow(frames[len(frames) // 2])
ax.set_axis_off()
