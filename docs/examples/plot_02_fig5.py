"""
The paper's Fig. 5 in 20 lines
==============================

The collocated PFL of Section IV drives the base to a step (the rod snaps) and to an arctan
reference (it does not), on the CP model. The scenarios are packaged
(:func:`rsip.scenario.load_scenario`: the reference, the LQR gains, the initial state).
"""

import matplotlib.pyplot as plt

from rsip.scenario import run_scenario

fig, axes = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
for name in ("fig5_step", "fig5_arctan"):
    run = run_scenario(name, t_final=30.0)
    traj = run.trajectory
    axes[0].plot(traj.t, traj.q[:, 0], label=f"{name}: theta_r")
    axes[1].plot(traj.t, traj.tau, label=f"{name}: tau")
    print(name, "snaps at", [round(e.time, 3) for e in run.snaps], "s")
axes[0].set(ylabel="base angle [rad]")
axes[1].set(xlabel="t [s]", ylabel="torque [N m]")
for ax in axes:
    ax.legend(loc="upper left")
