"""Compile (or load from the cache) every compiled kernel ahead of time: ``python -m rsip.fast.warmup``.

A fresh install compiles the numba kernels on the first compiled call (about a minute per group
on two cores, see :func:`rsip.fast.compile_notice`). Running this once after set-up moves that
cost out of the first ``rsip simulate`` / ``rsip reproduce``. It exercises what those use:

* ``CP``: the CP kernel (terms, tip and potential, the rod-density variant), its forward
  dynamics for one state and in batches (the per-state loop, the blocked batch kernel on one
  core and on all cores), and the compiled closed loop and Radau integrator for an open-loop run
  and a collocated-PFL run (arctan reference, sigmoid payload; continuous and under a zero-order
  hold) and a run of the sampled robust PFL (:func:`rsip.control.robust_controller`);
* ``SP``: the same for the planar SP kernel.

Every closed-loop entry point links both kernels (the model kind is a run-time value), so the
two groups share most of their machine code. With ``parallel=True`` and both groups the work is
split for two processes: first the CP kernel beside the SP kernel, then the integrator beside
the forward-dynamics entry points (each loading the other's kernel from the disk cache), then a
check in this process that every run of both groups finds its machine code cached.
"""

from __future__ import annotations

import argparse
import sys
import time

__all__ = ["GROUPS", "warmup", "main"]

GROUPS = ("CP", "SP")


def _models(group: str):
    from rsip.models.cp import CurvatureModel
    from rsip.models.sp import StrainModel
    from rsip.params import PAPER, Params

    if group == "CP":  # lumped masses (blocked batch kernel) and a rod density (per-state loop)
        return [CurvatureModel(PAPER), CurvatureModel(Params(rho=0.1))]
    return [StrainModel(PAPER)]


def _forward(group: str) -> None:
    """Forward dynamics: one state and every batch size class of :func:`rsip.fast.dispatch.forward_dynamics`."""
    import numpy as np

    from rsip.fast import dispatch

    for model in _models(group):
        dyn = model.regularized
        nq = dyn.nq
        rng = np.random.default_rng(0)
        q = np.zeros(nq)
        q[0] = 0.3
        dyn.forward_dynamics(q, np.zeros(nq), 0.1, engine="compiled")
        sizes = [8, 300]
        if group == "CP" and dyn.params.rho == 0.0:
            sizes = [8, 100, dispatch._PARALLEL_BLOCKS_MIN]
        for n in sizes:
            Q = rng.uniform(-0.5, 0.5, (n, nq))
            dyn.forward_dynamics(Q, np.zeros_like(Q), np.zeros(n), engine="compiled")


def _integrate(group: str) -> None:
    """Open-loop and collocated-PFL runs on the compiled engine (integrator, closed loop, outputs)."""
    import numpy as np

    from rsip.control.pfl import CollocatedPFL
    from rsip.control.robust import robust_controller
    from rsip.control.payload import SigmoidPayload
    from rsip.references import arctan_reference
    from rsip.simulate import simulate

    model = _models(group)[0]
    x0 = np.zeros(2 * model.nq)
    x0[0] = 0.3
    simulate(model, t_final=0.02, x0=x0, engine="compiled")
    ctrl = CollocatedPFL(model, reference=arctan_reference(t_shift=0.0))
    simulate(model, t_final=0.02, x0=x0, controller=ctrl, engine="compiled",
             payload=SigmoidPayload(m_obj=0.1, a=4.0, t_act=0.01))
    simulate(model, t_final=0.02, x0=x0, controller=ctrl, engine="compiled", control_period=0.005)  # sampled loop
    robust = robust_controller(model, reference=arctan_reference(t_shift=0.0), kp=10.0, kd=4.0,
                               control_period=0.005)
    simulate(model, t_final=0.02, x0=x0, controller=robust, engine="compiled")  # the sampled robust law


def _kernel(group: str) -> None:
    """The model kernel itself (the callee every closed-loop entry point links); ``"CP-parallel"``:
    the blocked CP batch kernel on all cores (run beside the SP kernel to balance the processes)."""
    import numpy as np

    from rsip.fast import cp, sp

    dyn = _models(group[:2])[0].regularized
    _, data = dyn.compiled_kernel()
    nq = dyn.nq
    q, qd = np.full(nq, 0.1), np.zeros(nq)
    M, c, G = np.empty((nq, nq)), np.empty(nq), np.empty(nq)
    if group == "SP":
        sp.terms(q, qd, 0.0, data, M, c, G)
        sp.gravity_potential(q, 0.0, data)
        return
    if group == "CP":
        cp.terms(q, qd, 0.0, data, M, c, G)
        cp.terms_extra(q, qd, 0.0, data, M, c, G, np.empty(3))
        cp.gravity_potential(q, 0.0, data)
    n = 100
    Q = np.full((n, nq), 0.1)
    out, T, DM = np.empty((n, nq)), np.zeros((n, 1)), np.zeros(n)
    A, K, D = (np.ascontiguousarray(a, dtype=float)
               for a in (dyn.input_matrix(), dyn.stiffness_matrix(), dyn.damping_matrix()))
    fn = cp.forward_batch_blocks if group == "CP-parallel" else cp.forward_batch_blocks_serial
    fn(data, Q, Q * 0.0, T, DM, A, K, D, out)


_TASKS = {"kernel": _kernel, "forward": _forward, "integrate": _integrate}


def _run_tasks(tasks: list[tuple[str, str]]) -> float:
    """Run ``[(task, group), ...]`` here, quietly; returns the wall time [s]."""
    from rsip.fast import _state

    _state["quiet"] = True
    t0 = time.perf_counter()
    try:
        for task, group in tasks:
            _TASKS[task](group)
    finally:
        _state["quiet"] = False
    return time.perf_counter() - t0


def warmup(groups=GROUPS, *, parallel: bool = True, progress: bool = True) -> dict:
    """Compile (or load) the kernels of ``groups`` (a subset of :data:`GROUPS`).

    Args:
      groups: ``"CP"`` and/or ``"SP"``: each compiles everything a compiled run of that model
        kind uses (which includes the closed loop shared by both).
      parallel: with both groups, compile in two processes (two cores); otherwise in this one.
      progress: a line on stderr per group / stage with its wall time.

    Returns:
      ``{group: wall seconds}`` of the work done for each group (with ``parallel=True`` the two
      processes' shares: CP kernel and integrator / SP kernel and forward dynamics), plus
      ``"total"``: the wall time of the whole warm-up.
    """
    groups = tuple(groups)
    bad = [g for g in groups if g not in GROUPS]
    if bad or not groups:
        raise ValueError(f"groups must be a non-empty subset of {GROUPS}, got {groups!r}")
    from rsip import fast

    if not fast.available():
        raise RuntimeError("numba is not importable: there is nothing to compile (the scipy engine runs)")
    groups = tuple(dict.fromkeys(groups))

    def say(text):
        if progress:
            print(f"rsip.fast.warmup: {text}", file=sys.stderr, flush=True)

    say(f"kernel cache {fast.cache_dir()}")
    t_all = time.perf_counter()
    out: dict = {}
    if parallel and len(groups) == 2:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        plan = [("kernels", [[("kernel", "CP")], [("kernel", "SP"), ("kernel", "CP-parallel")]]),
                ("integrator | forward dynamics", [[("integrate", "CP")], [("forward", "SP"), ("forward", "CP")]])]
        shares = {"CP": 0.0, "SP": 0.0}
        with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("spawn")) as pool:
            for name, (a, b) in plan:
                t0 = time.perf_counter()
                fa, fb = pool.submit(_run_tasks, a), pool.submit(_run_tasks, b)
                wa, wb = fa.result(), fb.result()
                shares["CP"] += wa
                shares["SP"] += wb
                say(f"{name}: {wa:.0f} s | {wb:.0f} s (wall {time.perf_counter() - t0:.0f} s)")
        t0 = time.perf_counter()
        _run_tasks([(task, g) for g in groups for task in ("forward", "integrate")])  # all cached now
        say(f"check of both groups: {time.perf_counter() - t0:.0f} s")
        out.update(shares)
    else:
        for g in groups:
            tasks = [("kernel", g)] + ([("kernel", "CP-parallel")] if g == "CP" else [])
            w = _run_tasks(tasks + [("forward", g), ("integrate", g)])
            out[g] = w
            say(f"{g}: {w:.0f} s")
    out["total"] = time.perf_counter() - t_all
    say(f"done in {out['total']:.0f} s")
    return out


def main(argv=None) -> int:
    """``python -m rsip.fast.warmup [--groups CP SP] [--serial] [--quiet]``; returns the exit status."""
    ap = argparse.ArgumentParser(prog="python -m rsip.fast.warmup",
                                 description="compile rsip's numba kernels ahead of the first run")
    ap.add_argument("--groups", nargs="+", choices=GROUPS, default=list(GROUPS), help="kernel groups (default: all)")
    ap.add_argument("--serial", action="store_true", help="compile in this process only")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    args = ap.parse_args(argv)
    try:
        warmup(args.groups, parallel=not args.serial, progress=not args.quiet)
    except RuntimeError as exc:
        print(f"rsip.fast.warmup: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
