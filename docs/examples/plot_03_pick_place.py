"""
Pick and place by the snap, and the calibrated plan on the chain
================================================================

The planner of Section V-A holds the base on one branch, picks a 0.3 kg object, and ramps the
base past the loaded fold so that the rod snaps across and places it. A plan made on CP places
the object on CP; on the MuJoCo chain the fold is elsewhere, so the same plan misses.
:func:`rsip.planning.calibrated_plan` measures the fold on the chain itself and re-chooses the
two hold angles on the chain's own rest states. :func:`rsip.transfer.transfer_study` runs both
plans, each under the plant's exact PFL.
"""

import matplotlib.pyplot as plt

from rsip.transfer import transfer_study

study = transfer_study(["CP", "chain:11"], scenario="pick_place", plan=("model", "calibrated"),
                       controllers="exact")
for row in study.rows:
    print(f"{row['plant']:8s} {row['plan']:10s} snap at {row['snap_time']:.2f} s, "
          f"place error {1e3 * row['place_error']:.2f} mm")

# %%
# The base angle of each run: the calibrated plan holds the chain at other angles.
fig, ax = plt.subplots(figsize=(7, 3.5))
for row, traj in zip(study.rows, study.trajectories):
    ax.plot(traj["t"], traj["theta_r"], label=f"{row['plant']}, {row['plan']} plan")
ax.set(xlabel="t [s]", ylabel="theta_r [rad]")
ax.legend()
