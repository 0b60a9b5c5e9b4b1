"""Compile (or load from the cache) every compiled kernel ahead of time: ``python -m rsip.sim.warmup``.

A fresh install compiles the numba kernels on the first compiled call (see
:func:`rsip.fast.compile_notice`). Running this once after set-up (``make setup`` does) moves that
cost out of the first ``rsip simulate`` / ``rsip reproduce``: it calls every compiled entry point
the public API reaches, through the public API where there is one, with the argument types that
API passes (:data:`TASKS`, each for a group, ``"CP"`` or ``"SP"``):

* ``kernels``: the model kernel (CP: terms, tip and potential, the rod-density terms; SP: terms
  and potential) and the PFL's eigen-solve, which every closed-loop entry point links;
* ``statics``: the compiled static terms of the equilibrium analysis (:mod:`rsip.fast.statics`);
* ``rhs``, ``post``: the closed loop's right-hand side and its output pass on a compiled run's
  context (:mod:`rsip.fast.closed_loop`);
* ``forward``: forward dynamics of one state (also the route of the sampled robust PFL's Python
  law), of a batch, of a large batch in threads, and for lumped-mass CP the blocked batch kernel
  (:func:`rsip.fast.dispatch.forward_dynamics`);
* ``continuous``: compiled runs of the open loop and of the collocated PFL (a sigmoid payload);
* ``held``: compiled runs under a zero-order hold (the collocated PFL, the sampled robust PFL of
  :func:`rsip.control.robust_controller`, a Python controller);
* ``chain``: the MuJoCo chain's compiled law (:mod:`rsip.fast.chain_loop`), the collocated and the
  sampled robust PFL.

Every closed-loop entry point links both model kernels (the model kind is a run-time value), so
the groups share most of their machine code: the first to run compiles it, the other loads it.
With ``parallel=True`` and both groups the tasks run in two processes (:data:`LANES`), ordered so
that no entry point is compiled by both. ``tests/test_warmup.py`` checks that nothing the public
API runs compiles afterwards.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings

__all__ = ["GROUPS", "LANES", "TASKS", "main", "warmup"]

GROUPS = ("CP", "SP")


def _model(group: str, **params):
    from rsip.models.cp import CurvatureModel
    from rsip.models.sp import StrainModel
    from rsip.params import Params

    return (CurvatureModel if group == "CP" else StrainModel)(Params(**params))


def _kernels(group: str) -> None:
    """The model kernel itself (the callee every closed-loop entry point links)."""
    import numpy as np

    from rsip.fast import cp, sp
    from rsip.fast.linalg import sym_eig_jacobi

    dyn = _model(group).regularized
    _, data = dyn.compiled_kernel()
    nq = dyn.nq
    q, qd = np.full(nq, 0.1), np.zeros(nq)
    M, c, G = np.empty((nq, nq)), np.empty(nq), np.empty(nq)
    if group == "SP":
        sp.terms(q, qd, 0.0, data, M, c, G)
        sp.gravity_potential(q, 0.0, data)
        return
    cp.terms(q, qd, 0.0, data, M, c, G)
    cp.terms_extra(q, qd, 0.0, data, M, c, G, np.empty(3))
    cp.gravity_potential(q, 0.0, data)
    A = np.eye(3)
    sym_eig_jacobi(A, np.empty(3), np.empty((3, 3)), A)  # the PFL's eigen-solve of M22 (nq > 3)


def _forward(group: str) -> None:
    """Forward dynamics: one state (also what the sampled robust PFL's Python law calls) and every
    batch size class of :func:`rsip.fast.dispatch.forward_dynamics`."""
    import numpy as np

    from rsip.fast import dispatch

    models = [_model(group)] + ([_model(group, rho=0.1)] if group == "CP" else [])
    for model in models:
        dyn = model.regularized
        q = np.full(dyn.nq, 0.1)
        dyn.forward_dynamics(q, 0.0 * q, 0.1, backend="compiled")
        sizes = [8, dispatch._PARALLEL_MIN]
        if group == "CP" and dyn.params.rho == 0.0:  # the blocked kernel, serial and threaded
            sizes = [8, 64, dispatch._PARALLEL_BLOCKS_MIN]
        for n in sizes:
            dyn.forward_dynamics(np.tile(q, (n, 1)), q, 0.1, backend="compiled")


def _statics(group: str) -> None:
    """The compiled static terms (gravity and its Jacobian) of the equilibrium analysis."""
    import numpy as np

    from rsip.fast.statics import StaticsKernel

    model = _model(group)
    StaticsKernel(model).evaluate(np.full((4, model.nq), 0.1), 0.0, True)


def _closed_loop(group: str, what: str) -> None:
    """One direct call of the closed loop's right-hand side (``"rhs"``, which the integrator
    links) or of its output pass (``"post"``, :func:`rsip.fast.closed_loop.post`) on the context of
    a compiled PFL run, built as :func:`rsip.sim.compiled.simulate_compiled` builds it: so that the
    two compile apart from the integrator (in the other process)."""
    import numpy as np

    from rsip.control.pfl import CollocatedPFL
    from rsip.fast import closed_loop
    from rsip.sim import compiled as engine
    from rsip.references import arctan_reference

    model = _model(group)
    plan = engine.compiled_plan(model, controller=CollocatedPFL(model, reference=arctan_reference(t_shift=0.0)))
    ctx, work = engine._ctx(plan), engine._work(plan.nq)
    y = np.zeros(2 * plan.nq + 2)
    y[0] = 0.3
    if what == "rhs":
        closed_loop.rhs(0.0, y, np.empty_like(y), ctx, work)
        return
    n = 2
    closed_loop.post(np.zeros(n), np.tile(y, (n, 1)), n, ctx, work, np.zeros(n), np.zeros(n), np.zeros(n),
                     np.zeros((n, 2)))


def _rhs(group: str) -> None:
    _closed_loop(group, "rhs")


def _post(group: str) -> None:
    _closed_loop(group, "post")


def _continuous(group: str) -> None:
    """Compiled runs in continuous time: open loop, the collocated PFL with a sigmoid payload."""
    import numpy as np

    from rsip.control.payload import SigmoidPayload
    from rsip.control.pfl import CollocatedPFL
    from rsip.references import arctan_reference
    from rsip.sim import simulate

    model = _model(group)
    x0 = np.zeros(2 * model.nq)
    x0[0] = 0.3
    simulate(model, t_final=0.01, x0=x0, backend="compiled")
    simulate(model, t_final=0.01, x0=x0, backend="compiled",
             controller=CollocatedPFL(model, reference=arctan_reference(t_shift=0.0)),
             payload=SigmoidPayload(m_obj=0.1, a=4.0, t_act=0.005))


def _held(group: str) -> None:
    """Compiled runs under a zero-order hold: the collocated PFL, the sampled robust PFL, a Python
    controller."""
    import numpy as np

    from rsip.control.pfl import CollocatedPFL
    from rsip.control.robust import robust_controller
    from rsip.references import arctan_reference
    from rsip.sim import simulate

    model = _model(group)
    x0 = np.zeros(2 * model.nq)
    x0[0] = 0.3
    ref = arctan_reference(t_shift=0.0)
    simulate(model, t_final=0.01, x0=x0, backend="compiled", controller=CollocatedPFL(model, reference=ref),
             control_period=0.005)
    robust = robust_controller(model, reference=ref, kp=10.0, kd=4.0, control_period=0.005)
    simulate(model, t_final=0.01, x0=x0, backend="compiled", controller=robust)
    simulate(model, t_final=0.01, x0=x0, backend="compiled", controller=lambda t, q, qd: 0.0, control_period=0.005)


def _chain(group: str) -> None:
    """The MuJoCo chain's compiled law: the collocated PFL and the sampled robust PFL of the
    group's model, in the native loop and in the Python loop (``backend="python"``, which calls
    the law on its own)."""
    from rsip.control.pfl import CollocatedPFL
    from rsip.control.robust import robust_controller
    from rsip.mujoco import Chain
    from rsip.params import Params
    from rsip.references import arctan_reference
    from rsip.sim import simulate

    chain = Chain(Params(), n_links=4)
    model = _model(group)
    ref = arctan_reference(t_shift=0.0)
    simulate(chain, t_final=0.002, controller=CollocatedPFL(model, reference=ref))
    simulate(chain, t_final=0.002, controller=robust_controller(model, reference=ref, kp=10.0, kd=4.0))
    chain.simulate(t_final=0.002, controller=CollocatedPFL(model, reference=ref), backend="python")
    chain.simulate(t_final=0.002, controller=robust_controller(model, reference=ref, kp=10.0, kd=4.0),
                   backend="python")


TASKS = {"kernels": _kernels, "statics": _statics, "rhs": _rhs, "post": _post, "forward": _forward,
         "continuous": _continuous, "held": _held, "chain": _chain}
"""The warm-up's tasks by name; each takes a group (``"CP"`` or ``"SP"``)."""

LANES = (
    (("kernels", "CP"), ("statics", "CP"), "kernels SP", ("rhs", "CP"), "post CP", ("continuous", "CP"), "chain CP",
     ("held", "CP"), ("rhs", "SP"), ("post", "SP"), ("continuous", "SP"), ("held", "SP")),
    (("kernels", "SP"), ("statics", "SP"), "kernels CP", ("post", "CP"), ("chain", "CP"), ("forward", "SP"),
     ("forward", "CP"), ("chain", "SP")),
)
"""The two processes of the parallel warm-up: each runs its tasks in order, and a task's name
given alone waits until the other process has finished that task. What two entry points both
link is compiled once, before either: the model kernels first (CP in one process, SP in the
other); then the integrator's chain of compiles (right-hand side, integrator, sampled loop) in
the first process, and beside it what branches off it (the output pass, the chain's law with the
sampled robust law that the sampled loop links, forward dynamics) in the second. Every task of
both groups is in one lane: the last ones only load machine code the lanes made."""


def _run_tasks(tasks: list[tuple[str, str]]) -> float:
    """Run ``[(task, group), ...]`` here, quietly; returns the wall time [s]."""
    from rsip.fast import _state

    _state["quiet"] = True
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # design warnings of the tiny runs: only the compile matters
            for task, group in tasks:
                TASKS[task](group)
    finally:
        _state["quiet"] = False
    return time.perf_counter() - t0


def _lane(tasks: tuple, done: dict, progress) -> float:
    """Run one lane of :data:`LANES` (``done``: an event per task, set when a task finishes and
    waited on by name); returns the wall time [s] of its own tasks."""
    from rsip.fast import _state

    _state["quiet"] = True
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for item in tasks:
            if isinstance(item, str):
                done[item].wait()
                continue
            task, group = item
            t = time.perf_counter()
            TASKS[task](group)
            done[f"{task} {group}"].set()
            progress.put(f"{task} {group}: {time.perf_counter() - t:.0f} s")
    return time.perf_counter() - t0


def _run_lanes(say) -> dict:
    """:data:`LANES` in two processes; ``{"CP": first lane's wall time, "SP": the second's}``."""
    import multiprocessing
    import queue

    ctx = multiprocessing.get_context("spawn")
    names = {f"{task} {group}" for lane in LANES for task, group in (i for i in lane if not isinstance(i, str))}
    done = {name: ctx.Event() for name in names}
    progress = ctx.Queue()
    results = ctx.Queue()
    procs = [ctx.Process(target=_lane_main, args=(k, lane, done, progress, results), daemon=True)
             for k, lane in enumerate(LANES)]
    for p in procs:
        p.start()
    walls: dict = {}
    try:
        while len(walls) < len(procs):
            try:
                say(progress.get(timeout=0.2))
            except queue.Empty:
                pass
            while not results.empty():
                k, wall, error = results.get()
                if error:
                    raise RuntimeError(f"warm-up process {k + 1} failed: {error}")
                walls[k] = wall
            for k, p in enumerate(procs):
                if k not in walls and not p.is_alive() and results.empty():
                    try:  # its last words may still be on their way
                        results.put(results.get(timeout=2.0))
                    except queue.Empty:
                        raise RuntimeError(f"warm-up process {k + 1} exited with status {p.exitcode}") from None
        while not progress.empty():
            say(progress.get())
    finally:
        for p in procs:
            if p.is_alive():
                p.terminate()
            p.join()
    return {"CP": walls[0], "SP": walls[1]}


def _lane_main(k: int, lane: tuple, done: dict, progress, results) -> None:
    try:
        wall = _lane(lane, done, progress)
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, which raises it
        for ev in done.values():  # the other lane must not wait for this one forever
            ev.set()
        results.put((k, 0.0, f"{type(exc).__name__}: {exc}"))
        return
    results.put((k, wall, ""))


def warmup(groups=GROUPS, *, parallel: bool = True, progress: bool = True) -> dict:
    """Compile (or load) the kernels of ``groups`` (a subset of :data:`GROUPS`).

    Args:
      groups: ``"CP"`` and/or ``"SP"``: each compiles everything a compiled run of that model
        kind uses (which includes the closed loop shared by both).
      parallel: with both groups, compile in two processes (two cores); otherwise in this one.
      progress: a line on stderr per group / stage with its wall time.

    Returns:
      ``{group: wall seconds}`` of the work done for each group (with ``parallel=True`` the two
      processes' shares of :data:`PLAN`, the first as ``"CP"``, the second as ``"SP"``), plus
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
            print(f"rsip.sim.warmup: {text}", file=sys.stderr, flush=True)

    say(f"kernel cache {fast.cache_dir()}")
    t_all = time.perf_counter()
    out: dict = {}
    if parallel and len(groups) == 2:
        out.update(_run_lanes(say))
    else:
        for g in groups:
            w = _run_tasks([(task, g) for task in TASKS])
            out[g] = w
            say(f"{g}: {w:.0f} s")
    out["total"] = time.perf_counter() - t_all
    say(f"done in {out['total']:.0f} s")
    return out


def main(argv=None) -> int:
    """``python -m rsip.sim.warmup [--groups CP SP] [--serial] [--quiet]``; returns the exit status."""
    ap = argparse.ArgumentParser(prog="python -m rsip.sim.warmup",
                                 description="compile rsip's numba kernels ahead of the first run")
    ap.add_argument("--groups", nargs="+", choices=GROUPS, default=list(GROUPS), help="kernel groups (default: all)")
    ap.add_argument("--serial", action="store_true", help="compile in this process only")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    args = ap.parse_args(argv)
    try:
        warmup(args.groups, parallel=not args.serial, progress=not args.quiet)
    except RuntimeError as exc:
        print(f"rsip.sim.warmup: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
