"""
Model validation on your own rod
================================

Before trusting a reduced model on a new rod, compare it with the references on the three
questions that matter for the R-SIP: where the rod rests with the base held (statics), where the
blue-sky fold is (the snap), and how it falls. Here a stiffer, lighter rod than the paper's, with
CP(2) (the paper's affine curvature), CP(4) in the Legendre basis, the 21-link MuJoCo chain and,
for the statics, the exact elastica.
"""

import matplotlib.pyplot as plt
import numpy as np

from rsip import CurvatureModel, Params, blue_sky_angle, equilibria, simulate
from rsip.elastica import Elastica
from rsip.mujoco import Chain

rod = Params(k=1.5, m=0.8)  # your rod: bending stiffness k [N m/rad], tip mass m [kg]
plants = {
    "CP(2)": CurvatureModel(rod),
    "CP(4) Legendre": CurvatureModel(rod.replace(n=4), basis="legendre"),
    "chain N=21": Chain(rod, n_links=21),
    "elastica": Elastica(rod),
}

# %%
# Statics and the blue-sky angle: one vocabulary for every plant
# (:func:`rsip.equilibria`, :func:`rsip.blue_sky_angle`).
theta_rd = 1.0
exact = min(equilibria(plants["elastica"], theta_rd), key=lambda e: e.tip[1])
for name, plant in plants.items():
    rest = min(equilibria(plant, theta_rd), key=lambda e: e.tip[1])  # the hanging branch
    print(f"{name:15s} theta_rd* = {blue_sky_angle(plant):.5f} rad, "
          f"tip at theta_rd = 1: {np.round(rest.tip, 4)} ({1e3 * np.linalg.norm(rest.tip - exact.tip):.2f} mm "
          f"from the elastica)")

# %%
# An open-loop fall from a tilted base (3 s), at rest: the tip's height on every dynamic plant.
# One driver, :func:`rsip.simulate`, for the analytic models and the chain alike.
fig, ax = plt.subplots(figsize=(7, 3.5))
for name in ("CP(2)", "CP(4) Legendre", "chain N=21"):
    plant = plants[name]
    nq = 3 if name.startswith("chain") else plant.nq  # the chain starts from a CP(2) shape
    x0 = np.zeros(2 * nq)
    x0[0] = 0.3
    traj = simulate(plant, t_final=3.0, x0=x0)
    ax.plot(traj.t, traj.tip[:, 1], label=name)
ax.set(xlabel="t [s]", ylabel="tip height [m]", title="open-loop fall from theta_r = 0.3 rad")
ax.legend()
