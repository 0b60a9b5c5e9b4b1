"""
Your own controller, on every plant
===================================

A controller is any callable ``u(t, q, qd) -> tau`` (:mod:`rsip.control.base`). This one is a PD on
the base angle with a rigid-pendulum guess of the holding torque, written in ten lines (the guess
is not the soft rod's, so the base settles off the reference: the PFL computes it exactly); the same
object runs on CP, SP and the MuJoCo chain (on the chain it sees the chain's fitted CP
coordinates). Without a compiled form it runs on scipy's integrator on the analytic plants.
The rod gets a hub inertia ``J_r``: a torque-controlled chain without one has no base inertia of
its own, and a plain PD on it is unstable at any practical timestep.
"""

import matplotlib.pyplot as plt
import numpy as np

from rsip import CurvatureModel, Params, StrainModel, simulate
from rsip.mujoco import Chain


class BasePD:
    """tau = kp (theta_ref - theta_r) - kd theta_r_dot + m g L sin(theta_r) / 2 (a rigid guess)."""

    def __init__(self, params: Params, theta_ref: float, kp: float = 20.0, kd: float = 6.0) -> None:
        self.p, self.theta_ref, self.kp, self.kd = params, theta_ref, kp, kd

    def __call__(self, t: float, q: np.ndarray, qd: np.ndarray) -> float:
        hold = self.p.m * self.p.g * self.p.L * np.sin(q[0]) / 2
        return self.kp * (self.theta_ref - q[0]) - self.kd * qd[0] + hold


p = Params(J_r=0.01)  # hub inertia [kg m^2]
fig, ax = plt.subplots(figsize=(7, 3.5))
for plant in (CurvatureModel(p), StrainModel(p), Chain(p, n_links=11)):
    traj = simulate(plant, t_final=3.0, controller=BasePD(p, theta_ref=0.5))
    ax.plot(traj.t, traj.q[:, 0], label=type(plant).__name__)
    print(type(plant).__name__, "theta_r(3 s) =", round(float(traj.q[-1, 0]), 4))
ax.axhline(0.5, color="k", lw=0.5)
ax.set(xlabel="t [s]", ylabel="theta_r [rad]")
ax.legend()
