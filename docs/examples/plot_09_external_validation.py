"""
External validation: classical solutions of the elastica
========================================================

Two classical results test the statics of every model independently of rsip's own elastica:

* the **large-deflection cantilever** under a tip load (Bisshopp and Drucker, 1945): a rod clamped
  horizontally, load ratio :math:`\\alpha = P L^2 / EI`; with :math:`p^2 = (1 + \\sin\\theta_0)/2`
  and :math:`\\sin\\varphi_1 = 1 / (\\sqrt{2}\\,p)`, the tip slope :math:`\\theta_0` solves
  :math:`\\sqrt{\\alpha} = K(p) - F(\\varphi_1, p)`, the reach is
  :math:`x / L = \\sqrt{2 \\sin\\theta_0 / \\alpha}` and the deflection
  :math:`\\delta / L = 1 - (2/\\sqrt{\\alpha})\\,(E(p) - E(\\varphi_1, p))` (elliptic integrals,
  :func:`scipy.special.ellipkinc`, :func:`scipy.special.ellipeinc`);
* the **buckling loads** of the upright rod: Euler's :math:`P L^2 / EI = \\pi^2 / 4` under a tip
  load, and Greenhill's :math:`\\rho g L^3 / EI = \\tfrac{9}{4} j_{-1/3}^2 = 7.837` under its own
  weight (:math:`j_{-1/3}` the first zero of the Bessel function :math:`J_{-1/3}`).

rsip's rod has :math:`EI = k L`, so the paper's rod with ``k = m g L / alpha`` is the cantilever
of load ratio ``alpha`` when its base is held at :math:`\\theta_{rd} = \\pi/2`. The buckling load of
a model is where the Hessian of its potential at the straight upright rod stops being positive
definite; the Hessian is affine in the weights, so two evaluations give it exactly.
"""

import matplotlib.pyplot as plt
import numpy as np
from scipy import optimize, special

from rsip import CurvatureModel, Params, equilibria
from rsip.mujoco import Chain

G, L = 9.81, 1.0


def bisshopp_drucker(alpha: float) -> np.ndarray:
    """The tip (x, y) of the horizontal cantilever, in rsip's frame (the rod along -x, sagging)."""
    def residual(th0):
        m = (1 + np.sin(th0)) / 2
        return special.ellipk(m) - special.ellipkinc(np.arcsin(1 / np.sqrt(2 * m)), m) - np.sqrt(alpha)

    th0 = optimize.brentq(residual, 1e-12, np.pi / 2 - 1e-12, xtol=1e-15)
    m = (1 + np.sin(th0)) / 2
    phi1 = np.arcsin(1 / np.sqrt(2 * m))
    reach = np.sqrt(2 * np.sin(th0) / alpha)
    sag = 1 - 2 / np.sqrt(alpha) * (special.ellipe(m) - special.ellipeinc(phi1, m))
    return np.array([-reach, -sag]) * L


EULER = np.pi ** 2 / 4
GREENHILL = 9 / 4 * optimize.brentq(lambda x: special.jv(-1 / 3, x), 1.0, 2.5, xtol=1e-15) ** 2


def models(params: Params):
    """The plants compared: CP(n) (Legendre basis from n = 3) and chains of N links (their light
    rod made negligible: 1e-9 kg/m)."""
    out = {f"CP({n})": CurvatureModel(params.replace(n=n), basis="monomial" if n == 2 else "legendre")
           for n in (2, 3, 4, 5, 6)}
    out.update({f"chain N={n}": Chain(params, n_links=n, regularization=1e-9) for n in (11, 21, 41, 81)})
    return out


# %%
# The cantilever: tip error of each model at P L^2 / EI = 1, 2, 5.
alphas = (1.0, 2.0, 5.0)
errors = {}
for alpha in alphas:
    ref = bisshopp_drucker(alpha)
    params = Params(k=1.0 * G * L / alpha)  # m = 1 kg at the tip
    for name, plant in models(params).items():
        tips = [e.tip for e in equilibria(plant, np.pi / 2)]
        errors.setdefault(name, []).append(min(np.linalg.norm(t - ref) for t in tips))
    print(f"alpha = {alpha:g}: Bisshopp-Drucker tip ({ref[0]:.6f}, {ref[1]:.6f}) m")
print(f"{'model':12s}" + "".join(f"  alpha={a:g} [m]" for a in alphas))
for name, errs in errors.items():
    print(f"{name:12s}" + "".join(f"  {e:13.2e}" for e in errs))
links = np.array([11, 21, 41, 81])
chain_errs = np.array([errors[f"chain N={n}"][1] for n in links])
orders = np.log(chain_errs[:-1] / chain_errs[1:]) / np.log(links[1:] / links[:-1])
print("chain, alpha = 2: observed orders", np.round(orders, 2))


# %%
# Buckling: the smallest load at which the straight upright rod stops being stable.
def critical(hessian_at, weight_a: float, weight_b: float) -> float:
    """The weight w at which H(w) = K + w H_w (passive block) becomes singular, from H at two weights."""
    ha, hb = hessian_at(weight_a), hessian_at(weight_b)
    hw = (hb - ha) / (weight_b - weight_a)
    k = ha - weight_a * hw
    lam = np.linalg.eigvals(np.linalg.solve(-hw, k)).real
    return float(lam[lam > 0].min())


def cp_hessian(n, **fields):
    model = CurvatureModel(Params(n=n, **fields), basis="monomial" if n == 2 else "legendre")
    q0 = np.zeros(model.nq)
    return (model.stiffness_matrix() + model.gravity_jacobian(q0))[1:, 1:]


def chain_hessian(n, **fields):
    chain = Chain(Params(**fields), n_links=n, regularization=1e-9 if fields.get("rho", 0) == 0 else 0.0)
    return chain.potential_hessian(np.zeros(chain.n_links))  # the free joints only


rows = []
for label, hess, sizes in (("CP", cp_hessian, (2, 3, 4, 5, 6)), ("chain", chain_hessian, (11, 21, 41, 81))):
    for n in sizes:
        m_crit = critical(lambda m, n=n, hess=hess: hess(n, m=m), 0.5, 1.0)  # tip mass [kg], k = 1, L = 1
        rho_crit = critical(lambda r, n=n, hess=hess: hess(n, m=0.0, rho=r), 0.5, 1.0)  # line density [kg/m]
        rows.append((f"{label}({n})" if label == "CP" else f"chain N={n}", m_crit * G, rho_crit * G))
print(f"Euler P L^2/EI = {EULER:.6f}, Greenhill rho g L^3/EI = {GREENHILL:.6f}")
for name, euler, greenhill in rows:
    print(f"{name:12s} tip load {euler:.6f} ({euler / EULER - 1:+.1e}), self-weight {greenhill:.6f} "
          f"({greenhill / GREENHILL - 1:+.1e})")

# %%
# Errors against resolution: CP converges spectrally, the chain at second order.
fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
cp_n = [2, 3, 4, 5, 6]
axes[0].semilogy(cp_n, [errors[f"CP({n})"][1] for n in cp_n], "o-", label="cantilever tip, alpha = 2 [m]")
axes[0].semilogy(cp_n, [abs(r[1] / EULER - 1) for r in rows[:5]], "s-", label="Euler load, relative")
axes[0].semilogy(cp_n, [abs(r[2] / GREENHILL - 1) for r in rows[:5]], "^-", label="Greenhill load, relative")
axes[0].set(xlabel="CP order n", title="CP(n)")
axes[1].loglog(links, chain_errs, "o-", label="cantilever tip, alpha = 2 [m]")
axes[1].loglog(links, [abs(r[1] / EULER - 1) for r in rows[5:]], "s-", label="Euler load, relative")
axes[1].loglog(links, [abs(r[2] / GREENHILL - 1) for r in rows[5:]], "^-", label="Greenhill load, relative")
axes[1].set(xlabel="chain links N", title="MuJoCo chain")
for ax in axes:
    ax.legend(fontsize=7)
fig.tight_layout()
