"""Cross-checks of the MuJoCo chain (rsip.mujoco) against the exact elastica and the CP/SP models.

Prints Markdown tables (for the README); ``--json FILE`` also writes the numbers.

Sections (``--only a,b``; default all):
  statics   chain equilibria (base held at theta_rd) against the elastica for N = 5..100, with the
            observed order, and the affine-curvature CP error against the same elastica
  bluesky   blue-sky angle theta_rd*(dm): chain (N = 5..100), elastica, CP and SP
  energy    energy balance with the controller off: E(t) - E(0) + W_diss against the step
  dynamics  Fig. 5 runs (step and arctan references): chain with the exact PFL for increasing N
            against CP with its PFL; tip error over time, snap time, final shape; and the CP PFL
            driving the chain through the reduced view (model mismatch)
  bench     real-time factor for N = 10, 20, 50, 100 with and without the Python PFL; rollout
            throughput with 1 and 2 threads

Usage: python scripts/chain_convergence.py [--only statics,bluesky] [--quick] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from collections.abc import Sequence

import numpy as np

from rsip import elastica as E
from rsip.models.cp import CurvatureModel
from rsip.mujoco import Chain, open_loop_rollout
from rsip.params import PAPER

SECTIONS = ("statics", "bluesky", "energy", "dynamics", "bench")


def _table(header: Sequence[str], rows: Sequence[Sequence]) -> str:
    def fmt(v):
        if isinstance(v, float):
            if math.isnan(v):
                return "-"
            return f"{v:.3e}" if (abs(v) < 1e-2 or abs(v) >= 1e4) and v != 0.0 else f"{v:.4f}"
        return str(v)

    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(fmt(v) for v in r) + " |" for r in rows]
    return "\n".join(lines)


def _order(e_coarse: float, e_fine: float, h_coarse: float, h_fine: float) -> float:
    return math.log(e_coarse / e_fine) / math.log(h_coarse / h_fine)


# --- statics -----------------------------------------------------------------------------------
def _cp_equilibria(cp: CurvatureModel, theta_rd: float, dm: float):
    from rsip.analysis.equilibria import zero_dynamics_equilibria

    return [(cp.tip_position(e.q), e.stable) for e in zero_dynamics_equilibria(cp, theta_rd, dm=dm)]


def statics(ns: Sequence[int], thetas: Sequence[float], dm: float = 0.0) -> dict:
    out = {"rows": [], "cp": []}
    cp = CurvatureModel(PAPER)
    for th in thetas:
        ref0 = E.elastica_equilibria(PAPER, th, dm=dm)  # the paper's massless rod
        prev = None
        for n in ns:
            chain = Chain(PAPER, n)
            ref = E.elastica_equilibria(PAPER, th, dm=dm, rho=chain.rho)  # the chain's light rod
            eqs = chain.static_equilibria(th, dm=dm)
            if len(eqs) != len(ref):
                err = float("nan")
            else:
                err = max(float(np.linalg.norm(e.tip - r.tip)) for e, r in zip(eqs, ref))
            order = _order(prev[1], err, prev[0], chain.h) if prev and not math.isnan(err) else float("nan")
            out["rows"].append(
                {
                    "theta_rd": th,
                    "n_links": n,
                    "h": chain.h,
                    "n_eq": len(eqs),
                    "n_elastica": len(ref),
                    "tip_error": err,
                    "order": order,
                    "stable": [e.stable for e in eqs] == [r.stable for r in ref],
                }
            )
            prev = (chain.h, err)
        cps = _cp_equilibria(cp, th, dm)
        errs = (
            [float(np.linalg.norm(t - r.tip)) for (t, _), r in zip(cps, ref0)]
            if len(cps) == len(ref0)
            else []
        )
        out["cp"].append(
            {
                "theta_rd": th,
                "n_eq": len(cps),
                "n_elastica": len(ref0),
                "tip_errors": errs,
                "tip_error": max(errs) if errs else float("nan"),
                "stable": [s for _, s in cps] == [r.stable for r in ref0],
            }
        )
    return out


def print_statics(res: dict) -> None:
    print("\n### Statics: chain against the exact elastica (tip position, max over the branches)\n")
    rows = [
        (
            r["theta_rd"],
            r["n_links"],
            r["h"],
            f"{r['n_eq']}/{r['n_elastica']}",
            r["tip_error"],
            r["order"],
            "yes" if r["stable"] else "NO",
        )
        for r in res["rows"]
    ]
    print(
        _table(
            [
                "theta_rd [rad]",
                "N",
                "h [m]",
                "equilibria chain/elastica",
                "tip error [m]",
                "observed order",
                "stability agrees",
            ],
            rows,
        )
    )
    print("\nAffine-curvature CP (rsip.analysis.equilibria) against the elastica of the massless rod:\n")
    rows = [
        (
            r["theta_rd"],
            f"{r['n_eq']}/{r['n_elastica']}",
            r["tip_error"],
            ", ".join(f"{e:.3e}" for e in r["tip_errors"]),
            "yes" if r["stable"] else "NO",
        )
        for r in res["cp"]
    ]
    print(
        _table(
            [
                "theta_rd [rad]",
                "equilibria CP/elastica",
                "max tip error [m]",
                "per branch [m]",
                "stability agrees",
            ],
            rows,
        )
    )


# --- blue-sky angle ----------------------------------------------------------------------------
def bluesky(ns: Sequence[int], dms: Sequence[float], with_sp: bool = True) -> dict:
    from rsip.analysis.equilibria import critical_angle

    out = {"rows": []}
    cp = CurvatureModel(PAPER)
    sp = None
    if with_sp:
        from rsip.models.sp import StrainModel

        sp = StrainModel(PAPER)
    for dm in dms:
        ref = E.blue_sky_angle(PAPER, dm=dm, rho=1e-3)
        row = {
            "dm": dm,
            "elastica_massless": E.blue_sky_angle(PAPER, dm=dm),
            "elastica": ref,
            "cp": critical_angle(cp, dm=dm),
            "sp": critical_angle(sp, dm=dm) if sp is not None else float("nan"),
            "chain": {},
        }
        for n in ns:
            row["chain"][n] = Chain(PAPER, n).blue_sky_angle(dm)
        out["rows"].append(row)
    return out


def print_bluesky(res: dict) -> None:
    print("\n### Blue-sky angle theta_rd*(dm) [rad] (largest base angle with three equilibria)\n")
    ns = list(res["rows"][0]["chain"])
    header = (
        ["dm [kg]"]
        + [f"chain N={n}" for n in ns]
        + ["elastica (rho=1e-3)", "elastica (rho=0)", "CP (affine)", "SP (affine)", "pi/2 (paper)"]
    )
    rows = [
        [r["dm"]]
        + [r["chain"][n] for n in ns]
        + [
            r["elastica"],
            r["elastica_massless"],
            r["cp"],
            r["sp"],
            math.pi / 2 if r["dm"] == 0 else float("nan"),
        ]
        for r in res["rows"]
    ]
    print(_table(header, rows))
    print("\nChain error against the elastica with the same light rod:\n")
    rows = []
    for r in res["rows"]:
        errs = [abs(r["chain"][n] - r["elastica"]) for n in ns]
        orders = [float("nan")] + [
            _order(errs[i], errs[i + 1], 1 / (ns[i] - 1), 1 / (ns[i + 1] - 1)) for i in range(len(ns) - 1)
        ]
        rows += [(r["dm"], n, e, o) for n, e, o in zip(ns, errs, orders)]
    print(_table(["dm [kg]", "N", "|theta* - elastica| [rad]", "observed order"], rows))


# --- energy ------------------------------------------------------------------------------------
def energy(ns: Sequence[int], dts: Sequence[float], t_final: float = 3.0) -> dict:
    out = {"rows": []}
    for n in ns:
        for dt in dts:
            chain = Chain(PAPER, n, timestep=dt)
            traj = chain.simulate(t_final=t_final, q0=[0.5, 1.0, 0.0], dt_out=0.01)
            bal = traj.energy - traj.energy[0] + traj.dissipated - traj.work_in
            out["rows"].append(
                {
                    "case": "paper damping",
                    "n_links": n,
                    "dt": dt,
                    "e0": float(traj.energy[0]),
                    "dissipated": float(traj.dissipated[-1]),
                    "max_balance": float(np.max(np.abs(bal))),
                    "rel": float(np.max(np.abs(bal)) / traj.dissipated[-1]),
                }
            )
    params = PAPER.replace(beta=0.0, beta_r=0.0, rho=0.05)
    for dt in (1e-4, 1e-5):
        traj = Chain(params, 6, timestep=dt).simulate(t_final=0.2, q0=[0.5, 1.0, 0.0], dt_out=0.01)
        err = float(np.max(np.abs(traj.energy - traj.energy[0])))
        out["rows"].append(
            {
                "case": "no damping, rho=0.05, 0.2 s",
                "n_links": 6,
                "dt": dt,
                "e0": float(traj.energy[0]),
                "dissipated": 0.0,
                "max_balance": err,
                "rel": err / abs(traj.energy[0]),
            }
        )
    return out


def print_energy(res: dict) -> None:
    print("\n### Energy balance with the controller off: max |E(t) - E(0) + W_diss(t)|\n")
    rows = [
        (r["case"], r["n_links"], r["dt"], r["e0"], r["dissipated"], r["max_balance"], r["rel"])
        for r in res["rows"]
    ]
    print(
        _table(
            [
                "case",
                "N",
                "timestep [s]",
                "E(0) [J]",
                "W_diss(t_f) [J]",
                "max balance error [J]",
                "relative (to W_diss, or E(0))",
            ],
            rows,
        )
    )


# --- dynamics ----------------------------------------------------------------------------------
def _snap_time(traj, t_from: float) -> float:
    """Time of the largest tip speed after ``t_from`` [s]."""
    v = np.linalg.norm(np.gradient(traj.tip, traj.t, axis=0), axis=1)
    mask = traj.t >= t_from
    return float(traj.t[mask][np.argmax(v[mask])])


def dynamics(ns: Sequence[int], t_final: float = 30.0, mismatch_n: int = 20) -> dict:
    from rsip.control.pfl import CollocatedPFL
    from rsip.references import arctan_reference, step_reference
    from rsip.sim import simulate

    out = {"runs": [], "mismatch": []}
    cp = CurvatureModel(PAPER)
    for name, ref in (("step pi/2 at 15 s", step_reference()), ("arctan(t - 15)", arctan_reference())):
        ctrl = CollocatedPFL(cp, reference=ref)
        kp, kd = ctrl.gains
        w0 = time.perf_counter()
        cp_traj = simulate(cp, t_final=t_final, x0=np.zeros(2 * cp.nq), controller=ctrl, dt_out=0.01)
        cp_wall = time.perf_counter() - w0
        cp_snap = _snap_time(cp_traj, 14.0)
        out["runs"].append(
            {
                "reference": name,
                "model": "CP (Radau)",
                "n_links": None,
                "wall_s": cp_wall,
                "tip_final": cp_traj.tip[-1].tolist(),
                "q_final": cp_traj.q[-1].tolist(),
                "snap_time": cp_snap,
                "max_tip_diff": 0.0,
                "rms_tip_diff": 0.0,
            }
        )
        for n in ns:
            chain = Chain(PAPER, n)
            tr = chain.simulate(t_final=t_final, reference=ref, kp=kp, kd=kd, dt_out=0.01)
            d = np.linalg.norm(tr.tip - cp_traj.tip, axis=1)
            out["runs"].append(
                {
                    "reference": name,
                    "model": "chain, exact PFL",
                    "n_links": n,
                    "wall_s": tr.meta["wall_s"],
                    "tip_final": tr.tip[-1].tolist(),
                    "q_final": tr.q[-1].tolist(),
                    "snap_time": _snap_time(tr, 14.0),
                    "max_tip_diff": float(d.max()),
                    "rms_tip_diff": float(np.sqrt(np.mean(d**2))),
                }
            )
    # the arctan reference tends to pi/2, above the exact rod's blue-sky angle (about 1.50 rad) but
    # below CP's (1.58): run it on past Fig. 5's 30 s to see whether and when the chain snaps
    chain = Chain(PAPER, 20)
    ctrl = CollocatedPFL(cp, reference=arctan_reference())
    tr = chain.simulate(
        t_final=2 * t_final, reference=arctan_reference(), kp=ctrl.kp, kd=ctrl.kd, dt_out=0.01
    )
    out["arctan_long"] = {
        "n_links": 20,
        "t_final": 2 * t_final,
        "snap_time": _snap_time(tr, t_final),
        "theta_rd_at_snap": float(arctan_reference()(_snap_time(tr, t_final))[0]),
        "tip_at_30s": tr.tip[np.searchsorted(tr.t, t_final)].tolist(),
        "tip_final": tr.tip[-1].tolist(),
        "chain_blue_sky": chain.blue_sky_angle(),
    }
    # the paper's LQR gains, with the massless and a light physical rod; then stiff gains
    for rho, gains in ((0.0, None), (0.1, None), (0.0, (400.0, 40.0))):
        params = PAPER.replace(rho=rho)
        cp_r = CurvatureModel(params)
        kw = {} if gains is None else {"kp": gains[0], "kd": gains[1]}
        ctrl = CollocatedPFL(cp_r, reference=step_reference(), **kw)
        chain = Chain(params, mismatch_n)
        row = {"rho": rho, "n_links": mismatch_n, "kp": ctrl.kp, "kd": ctrl.kd}
        try:
            tr = chain.simulate(t_final=t_final, controller=ctrl, dt_out=0.01)
            err = np.abs(ctrl.tracking_error(tr))
            row.update(
                ok=True,
                t_end=float(tr.t[-1]),
                tip_final=tr.tip[-1].tolist(),
                q_final=tr.q[-1].tolist(),
                max_tracking_error=float(err.max()),
                late_tracking_error=float(err[tr.t > 20.0].max()),
            )
        except Exception as exc:  # noqa: BLE001 - the instability is the result being reported
            part = getattr(exc, "trajectory", None)
            row.update(
                ok=False, error=str(exc), t_end=float(part.t[-1]) if part is not None and len(part) else 0.0
            )
        out["mismatch"].append(row)
    return out


def print_dynamics(res: dict) -> None:
    print("\n### Fig. 5 runs on the chain (exact PFL, LQR gains kp = 1, kd = sqrt 3) against CP\n")
    rows = [
        (
            r["reference"],
            r["model"],
            r["n_links"] or "-",
            r["snap_time"],
            f"({r['tip_final'][0]:.4f}, {r['tip_final'][1]:.4f})",
            ", ".join(f"{v:.3f}" for v in r["q_final"]),
            r["max_tip_diff"],
            r["rms_tip_diff"],
            r["wall_s"],
        )
        for r in res["runs"]
    ]
    print(
        _table(
            [
                "reference",
                "model",
                "N",
                "snap time [s]",
                "final tip [m]",
                "final q (reduced)",
                "max |tip - tip_CP| [m]",
                "rms [m]",
                "wall [s]",
            ],
            rows,
        )
    )
    a = res["arctan_long"]
    print(
        f"\nArctan reference continued to {a['t_final']:g} s on the chain (N = {a['n_links']}): "
        f"largest tip speed after 30 s at t = {a['snap_time']:.2f} s (theta_rd = {a['theta_rd_at_snap']:.4f} rad; "
        f"the chain's blue-sky angle is {a['chain_blue_sky']:.4f} rad); tip at 30 s "
        f"({a['tip_at_30s'][0]:.3f}, {a['tip_at_30s'][1]:.3f}) m, at the end ({a['tip_final'][0]:.3f}, "
        f"{a['tip_final'][1]:.3f}) m."
    )
    print("\nCP-model PFL driving the chain through the reduced view (model mismatch), step reference:\n")
    rows = []
    for r in res["mismatch"]:
        gains = f"{r['kp']:.3g}, {r['kd']:.3g}"
        if r["ok"]:
            tip = f"({r['tip_final'][0]:.4f}, {r['tip_final'][1]:.4f})"
            rows.append(
                (
                    r["rho"],
                    r["n_links"],
                    gains,
                    "completed",
                    r["t_end"],
                    tip,
                    r["max_tracking_error"],
                    r["late_tracking_error"],
                )
            )
        else:
            rows.append(
                (r["rho"], r["n_links"], gains, "diverged", r["t_end"], "-", float("nan"), float("nan"))
            )
    print(
        _table(
            [
                "rho [kg/m]",
                "N",
                "kp, kd",
                "outcome",
                "t reached [s]",
                "final tip [m]",
                "max |theta_rd - theta_r| [rad]",
                "same, t > 20 s",
            ],
            rows,
        )
    )


# --- benchmark ---------------------------------------------------------------------------------
def bench(
    ns: Sequence[int],
    t_sim: float = 5.0,
    rollout_n: int = 20,
    nbatch: int = 32,
    nstep: int = 1000,
    threads: Sequence[int] = (1, 2),
) -> dict:
    from rsip.mujoco.bench import benchmark_run

    out = {
        "rtf": [],
        "rollout": [],
        "machine": f"{platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} CPUs, Python {platform.python_version()}",
        "load_average": list(os.getloadavg()),
    }
    for n in ns:
        chain = Chain(PAPER, n)
        benchmark_run(chain, t_sim=0.2)  # warm up
        pfl = benchmark_run(chain, t_sim=t_sim, pfl=True).meta
        ol = benchmark_run(chain, t_sim=t_sim, pfl=False).meta
        out["rtf"].append(
            {
                "n_links": n,
                "pfl": pfl["realtime_factor"],
                "pfl_cpu": pfl["realtime_factor_cpu"],
                "open_loop": ol["realtime_factor"],
                "open_loop_cpu": ol["realtime_factor_cpu"],
            }
        )
    chain = Chain(PAPER, rollout_n)
    q0 = np.zeros((nbatch, rollout_n))
    q0[:, 0] = np.linspace(-1.0, 1.0, nbatch)
    states = chain.full_state(q0)
    for nth in threads:
        open_loop_rollout(chain, states[:2], nstep=10, nthread=nth)
        r = open_loop_rollout(chain, states, nstep=nstep, nthread=nth)
        out["rollout"].append(
            {
                "n_links": rollout_n,
                "nbatch": nbatch,
                "nstep": nstep,
                "nthread": nth,
                "steps_per_second": r.steps_per_second,
                "sim_seconds_per_second": r.steps_per_second * chain.model.opt.timestep,
            }
        )
    out["load_average_after"] = list(os.getloadavg())
    return out


def print_bench(res: dict) -> None:
    print(
        f"\n### Benchmark ({res['machine']}; load average {res['load_average'][0]:.1f} before, "
        f"{res['load_average_after'][0]:.1f} after; timestep 1 ms, implicitfast)\n"
    )
    rows = [(r["n_links"], r["pfl"], r["pfl_cpu"], r["open_loop"], r["open_loop_cpu"]) for r in res["rtf"]]
    print(
        _table(
            [
                "N",
                "RTF exact PFL (wall)",
                "RTF exact PFL (CPU time)",
                "RTF open loop (wall)",
                "RTF open loop (CPU time)",
            ],
            rows,
        )
    )
    print()
    rows = [
        (
            r["n_links"],
            r["nbatch"],
            r["nstep"],
            r["nthread"],
            r["steps_per_second"],
            r["sim_seconds_per_second"],
        )
        for r in res["rollout"]
    ]
    print(_table(["N", "batch", "steps each", "threads", "steps / s (wall)", "simulated s / s"], rows))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--only", default=",".join(SECTIONS), help="comma-separated sections")
    parser.add_argument("--quick", action="store_true", help="fewer chain sizes, shorter runs")
    parser.add_argument("--json", default=None, help="also write the numbers to this JSON file")
    args = parser.parse_args(argv)
    only = [s.strip() for s in args.only.split(",") if s.strip()]
    bad = [s for s in only if s not in SECTIONS]
    if bad:
        parser.error(f"unknown section(s) {bad}; choose from {SECTIONS}")
    q = args.quick
    ns = (5, 10, 20, 40) if q else (5, 10, 20, 40, 50, 80, 100)
    results = {}
    w0 = time.perf_counter()
    if "statics" in only:
        results["statics"] = statics(ns, (0.5, 2.0))
        print_statics(results["statics"])
    if "bluesky" in only:
        results["bluesky"] = bluesky(ns, (0.0, 0.3), with_sp=not q)
        print_bluesky(results["bluesky"])
    if "energy" in only:
        results["energy"] = energy((10, 20) if q else (10, 20, 50), (1e-3, 5e-4, 2.5e-4))
        print_energy(results["energy"])
    if "dynamics" in only:
        results["dynamics"] = dynamics((10, 20) if q else (10, 20, 50, 100), t_final=30.0)
        print_dynamics(results["dynamics"])
    if "bench" in only:
        results["bench"] = bench((10, 20) if q else (10, 20, 50, 100), t_sim=2.0 if q else 5.0)
        print_bench(results["bench"])
    print(f"\n(total wall time {time.perf_counter() - w0:.1f} s)", file=sys.stderr)
    if args.json:
        from rsip.io import atomic_write_text

        atomic_write_text(args.json, json.dumps(results, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
