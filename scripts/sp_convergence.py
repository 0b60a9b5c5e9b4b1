"""Convergence of the Strain Parametrization (rsip.models.sp) in the Magnus order and Gauss points.

Three tables, errors against a refined reference and the observed order ``log2(e_N / e_2N)``
when the number of intervals ``N`` doubles:

1. kinematics (3D rod: torsion, two bendings of order 2, elongation and shear): tip pose error
   vs ``N`` for Magnus orders 2, 4, 6 (expected orders 2, 4, 6);
2. dynamics with a distributed rod (planar, ``rho > 0``): ``M`` error vs ``N`` for Magnus 6 and
   1..4 Gauss points per interval (expected ``min(6, 2 * gauss)``: Gauss quadrature of the rod);
3. the defaults against CP (an independent route, eq. 42) over random states ``|theta| <= 10``.

Usage: ``python scripts/sp_convergence.py [--states 8] [--seed 0]``.
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
import time
from collections.abc import Sequence

import numpy as np

from rsip.models.cp import CurvatureModel
from rsip.models.sp import StrainModel, cp_sp_scaling, sp_from_cp
from rsip.params import Params

INTERVALS = (2, 4, 8, 16, 32)


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    n = len(a)
    return float(np.max(np.linalg.norm((a - b).reshape(n, -1), axis=-1) / np.linalg.norm(b.reshape(n, -1), axis=-1)))


def _row(label: str, errors: Sequence[float]) -> str:
    rates = [math.log2(e0 / e1) if e1 > 0 and e0 > 0 else float("nan") for e0, e1 in itertools.pairwise(errors)]
    cells = " ".join(f"{e:9.2e}" for e in errors)
    return f"{label:<22s} {cells}   " + " ".join(f"{r:5.2f}" for r in rates)


def _header(first: str) -> str:
    cols = " ".join(f"{'N=' + str(n):>9s}" for n in INTERVALS)
    rates = " ".join(f"{'r' + str(i + 1):>5s}" for i in range(len(INTERVALS) - 1))
    return f"{first:<22s} {cols}   {rates}"


def kinematics_table(rng: np.random.Generator, n_states: int) -> list[str]:
    params = Params(L=1.0, rho=0.5)
    modes = {"kx": 2, "ky": 2, "kz": 2, "sx": 1, "sy": 1}
    kw = {"modes": modes, "gravity_direction": [0.0, -1.0, 0.3], "regularization": 0.0}
    ref = StrainModel(params, magnus=6, intervals=256, gauss=2, **kw)
    q = rng.uniform(-4.0, 4.0, (n_states, ref.nq))
    q[:, 10:] *= 0.05  # stretch and shear small
    g_ref = ref.tip_frame(q)
    lines = ["1) tip pose error, 3D rod, gauss = 2 (expected order = Magnus order)", _header("magnus")]
    for order in (2, 4, 6):
        errs = []
        for n in INTERVALS:
            m = StrainModel(params, magnus=order, intervals=n, gauss=2, **kw)
            errs.append(float(np.max(np.abs(m.tip_frame(q) - g_ref))))
        lines.append(_row(f"{order}", errs))
    return lines


def quadrature_table(rng: np.random.Generator, n_states: int) -> list[str]:
    params = Params(L=1.0, rho=0.5, m=0.0)  # the rod only: M is a quadrature over the Gauss points
    ref = StrainModel(params, magnus=6, intervals=256, gauss=6, regularization=0.0)
    q = rng.uniform(-5.0, 5.0, (n_states, ref.nq))
    M_ref = ref.mass_matrix(q)
    lines = ["2) mass-matrix error, distributed rod, Magnus 6 (expected order = min(6, 2 gauss))",
             _header("gauss")]
    for ng in (1, 2, 3, 4):
        errs = [_rel(StrainModel(params, magnus=6, intervals=n, gauss=ng, regularization=0.0).mass_matrix(q), M_ref)
                for n in INTERVALS]
        lines.append(_row(f"{ng}", errs))
    return lines


def cp_table(rng: np.random.Generator, n_states: int) -> list[str]:
    lines = ["3) defaults vs CP (eq. 42 with theta_i = L^(i+1) q_i), |theta| <= 10, relative errors"]
    lines.append(f"{'L':>5s} {'rho':>5s} {'M':>9s} {'C':>9s} {'G':>9s}")
    for L, rho in ((1.0, 0.0), (1.0, 0.4), (0.6, 0.0), (2.5, 0.4)):
        p = Params(L=L, rho=rho)
        cp, sp = CurvatureModel(p).regularized, StrainModel(p).regularized
        th, thd = rng.uniform(-10.0, 10.0, (2, n_states, 3))
        q, qd = sp_from_cp(th, L), sp_from_cp(thd, L)
        T = cp_sp_scaling(L, 2)
        eM = _rel(sp.mass_matrix(q), T.T @ cp.mass_matrix(th) @ T)
        eC = _rel(sp.coriolis_matrix(q, qd), T.T @ cp.coriolis_matrix(th, thd) @ T)
        eG = _rel(sp.gravity(q), cp.gravity(th) @ T)
        lines.append(f"{L:5.2f} {rho:5.2f} {eM:9.2e} {eC:9.2e} {eG:9.2e}")
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--states", type=int, default=8, help="random states per table (default 8)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the numpy Generator")
    args = parser.parse_args(argv)
    if args.states < 1:
        parser.error("--states must be >= 1")
    t0 = time.perf_counter()
    for table in (kinematics_table, quadrature_table):
        print("\n".join(table(np.random.default_rng(args.seed), args.states)))
        print()
    print("\n".join(cp_table(np.random.default_rng(args.seed), 10 * args.states)))
    print(f"\n({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
