"""Measurements behind issue 14 items 3-5 (the README's transfer tables): the exact PFL and
:func:`rsip.control.robust_controller` on the MuJoCo chain at N = 21, 41, 81, hub inertia J_r on
model and chain, 1 kHz hold, the Fig. 5 step and arctan references from the Fig. 5 initial state.

    python scripts/transfer_experiments.py tracking OUT.json [--jr 0.01 0.0] [--n 21 41 81]
    python scripts/transfer_experiments.py diagnosis OUT.json

Each case is appended to OUT.json as it finishes (a long run leaves what it measured)."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from rsip.analysis.actuation import discrete_stability_limit, effective_base_inertia, static_torque_error
from rsip.control.robust import robust_controller
from rsip.models.cp import CurvatureModel
from rsip.mujoco import Chain, ExactPFL
from rsip.params import Params
from rsip.references import arctan_reference, step_reference
from rsip.scenario import load_scenario

KP, KD = 10.0, math.sqrt(21.0)  # Fig. 5: LQR with Q = diag(100, 1), R = 1


def fig5_x0() -> np.ndarray:
    scn = load_scenario("fig5_step")
    return scn.initial_state(CurvatureModel(Params()), scn.build_reference())


def hub_chain(J_r: float, n: int) -> Chain:
    chain = Chain(Params(J_r=J_r), n_links=n)
    assert chain.model.dof_armature[0] == J_r  # the hub inertia is the base hinge's armature
    return chain


def metrics(tr, ref, t_from: float) -> dict:
    e = np.abs(ref(tr.t)[0] - tr.q[:, 0])
    keep = tr.t >= t_from
    return {"base_error_max": float(e[keep].max()), "base_error_final": float(e[-1]),
            "theta0_final": float(tr.q[-1, 1]), "snapped": bool(tr.q[-1, 1] > 0.0),
            "peak_torque": float(np.max(np.abs(tr.tau)))}


def tracking(out: Path, jrs, ns, t_final: float, refs) -> None:
    x0 = fig5_x0()
    rows = json.loads(out.read_text()) if out.exists() else []
    for J_r in jrs:
        model = CurvatureModel(Params(J_r=J_r))
        for n in ns:
            chain = hub_chain(J_r, n)
            for name in refs:
                ref, t_from = (step_reference(), 16.0) if name == "step" else (arctan_reference(), 1.0)
                for ctrl_name in ("exact_pfl", "robust"):
                    if ctrl_name == "exact_pfl":
                        ctrl = ExactPFL(chain, reference=ref, kp=KP, kd=KD)
                    else:
                        ctrl = robust_controller(model, reference=ref, kp=KP, kd=KD, control_period=1e-3)
                        ctrl.reset()
                    row = {"plant": f"chain(N={n})", "n_links": n, "J_r": J_r, "reference": name,
                           "controller": ctrl_name}
                    w0 = time.perf_counter()
                    try:
                        tr = chain.simulate(t_final=t_final, controller=ctrl, q0=x0[:3])
                        row.update(metrics(tr, ref, t_from), failed=False,
                                   realtime_factor=float(tr.meta["realtime_factor"]))
                    except Exception as exc:  # noqa: BLE001 - a failed run is a row
                        row.update(failed=True, failure_reason=str(exc)[:200])
                    row["wall_s"] = time.perf_counter() - w0
                    print(json.dumps(row), flush=True)
                    rows.append(row)
                    out.write_text(json.dumps(rows, indent=1))


def diagnosis(out: Path) -> None:
    x0 = fig5_x0()
    q0 = x0[:3]
    res = {"cp": effective_base_inertia(CurvatureModel(Params()), q0), "chain": {}, "static": {}, "limits": {}}
    for n in (6, 11, 21, 41, 81):
        ch = Chain(Params(), n_links=n)
        res["chain"][n] = {"continuous": effective_base_inertia(ch, q0),
                           "one_step": effective_base_inertia(ch, q0, discrete_time=True)}
    ch = Chain(Params(), n_links=21)
    cp = CurvatureModel(Params())
    for th in (0.0, math.pi / 2):
        res["static"][th] = [{"tip_angle": e.tip_angle, "stable": e.stable, "tau_chain": e.tau_chain,
                              "tau_model": e.tau_model, "error": e.error}
                             for e in static_torque_error(cp, ch, th)]
    for g in (0.0, 1.0):
        for n in (21, 81):
            for J_r in (0.0, 1e-3, 0.01, 0.1):
                jm = res["cp"] + J_r
                jp = res["chain"][n]["continuous"] + J_r
                lim = discrete_stability_limit(jm, jp, KP, KD, 1e-3, observer_gain=g)
                res["limits"][f"g={g},N={n},J_r={J_r}"] = {
                    "ratio": lim.ratio, "rho": lim.spectral_radius, "stable": lim.stable,
                    "max_ratio": lim.max_stable_ratio, "min_J_r": lim.min_hub_inertia, "max_period": lim.max_period}
    out.write_text(json.dumps(res, indent=1, default=str))
    print(json.dumps(res, indent=1, default=str))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("what", choices=("tracking", "diagnosis"))
    ap.add_argument("out", type=Path)
    ap.add_argument("--jr", type=float, nargs="+", default=[0.01, 0.0])
    ap.add_argument("--n", type=int, nargs="+", default=[21, 41, 81])
    ap.add_argument("--refs", nargs="+", default=["step", "arctan"])
    ap.add_argument("--t-final", type=float, default=60.0)
    a = ap.parse_args(argv)
    if a.what == "tracking":
        tracking(a.out, a.jr, a.n, a.t_final, a.refs)
    else:
        diagnosis(a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
