"""Many chain runs at once: :func:`simulate_batch`.

Each run is :meth:`rsip.mujoco.Chain.simulate` on its own :class:`~rsip.mujoco.Chain` (its own
``MjModel`` and ``MjData``, so chains may differ in any parameter: mass, stiffness, damping,
``J_r``, payload, timestep) with its own controller (gains, control period, measurement). The
runs go to a pool of threads: the native loop (:func:`rsip.fast.chain_loop.run_steps`) releases
the GIL while it steps MuJoCo, so runs on different chains step in parallel, one per core. A run
that falls back to the Python loop (a plain Python controller) still runs, serialised by the GIL.

Every result is the one the same call gives alone, bit for bit: a run touches only its chain's
data and its controller's state. MuJoCo's warning handler is process-global, so the batch installs
one for all its runs (:func:`rsip.mujoco.chain.mujoco_messages`) and each run detects its own
warnings from its ``MjData``'s counters.

Scale. On ``w`` cores the batch's wall time is about ``ceil(runs / w)`` times one run's, less
the per-run set-up in Python (the design of the controller, the energies of the output samples),
which holds the GIL. On a 16-core machine a batch of 21-link chains should therefore run about
16 at a time (not measured here: the development machine has 2 cores). For thousands of runs a
GPU simulator (MJX in JAX, or MuJoCo Warp) steps all chains in one kernel per step; rsip's
compiled laws would then have to be written for that simulator, which they are not.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor

from rsip.errors import RsipError
from rsip.mujoco.chain import Chain, ChainTrajectory, mujoco_messages
from rsip.progress import ProgressArg, check_progress, reporter

__all__ = ["MAX_BATCH", "simulate_batch"]

MAX_BATCH = 100_000
"""Most runs one :func:`simulate_batch` call takes."""


def _per_run(name: str, value, n: int) -> list:
    """``value`` as one entry per run: a sequence of ``n`` entries as given, anything else repeated."""
    if isinstance(value, Sequence) and not isinstance(value, (str, bytes)):
        if len(value) != n:
            raise ValueError(f"{name} has {len(value)} entries for {n} chains; give one per chain")
        return list(value)
    return [value] * n


def simulate_batch(chains: Sequence[Chain], *, t_final: float, controllers=None, options=None,
                   workers: int | None = None, errors: str = "raise", progress: ProgressArg = False,
                   **common) -> list:
    """Run every chain of ``chains`` to ``t_final`` with :meth:`Chain.simulate`, on a thread pool.

    Args:
      chains: distinct :class:`Chain` objects of one ``n_links`` (one object twice is refused: a
        chain's run uses and leaves its state in its data).
      t_final: end time of every run [s].
      controllers: None (every run takes its input from ``common`` / ``options``), one controller
        per chain (distinct objects: a controller keeps its state and log), or None entries.
      options: None, or one mapping per chain of :meth:`Chain.simulate` keywords for that run
        (``qpos0``, ``control_period``, ``measurement``, ``payload``, ``reference``, ...); they
        override ``common``.
      workers: threads, 1 to the number of chains (default: :func:`rsip.fast.worker_count`, the
        usable cores).
      errors: ``"raise"`` (default): after every run has ended, the first failure is raised
        (a note names the run's index); ``"return"``: a failed run's entry is its exception.
      progress: False / None (default), True (a bar of the runs on stderr) or a callable
        ``progress(done, total, what)`` (:mod:`rsip.progress`).
      common: :meth:`Chain.simulate` keywords shared by every run (``dt_out``, ``backend``, ...).

    Returns:
      One :class:`~rsip.mujoco.ChainTrajectory` per chain, in order (an exception in place of a
      failed run with ``errors="return"``); ``meta["batch_index"]`` is the run's index.
    """
    check_progress(progress)
    chains = list(chains)
    n = len(chains)
    if not 1 <= n <= MAX_BATCH:
        raise ValueError(f"simulate_batch needs 1 to {MAX_BATCH:,} chains, got {n}")
    if not all(isinstance(c, Chain) for c in chains):
        bad = next(type(c).__name__ for c in chains if not isinstance(c, Chain))
        raise ValueError(f"chains must be rsip.mujoco.Chain objects, got a {bad}")
    if len({id(c) for c in chains}) != n:
        raise ValueError("chains holds one Chain object more than once; build one Chain per run")
    sizes = sorted({c.n_links for c in chains})
    if len(sizes) != 1:
        raise ValueError(f"chains must have one n_links, got {sizes}")
    ctrls = _per_run("controllers", controllers, n) if controllers is not None else [None] * n
    shared = [c for c in ctrls if c is not None]
    if len({id(c) for c in shared}) != len(shared):
        raise ValueError("controllers holds one controller object more than once; build one per run")
    opts = [{}] * n if options is None else _per_run("options", options, n)
    if not all(isinstance(o, Mapping) for o in opts):
        raise ValueError("options must be one mapping of Chain.simulate keywords per chain")
    for key in ("t_final", "controller", "messages", "progress"):
        if key in common or any(key in o for o in opts):
            raise ValueError(f"{key!r} is an argument of simulate_batch itself, not an option of the runs")
    if errors not in ("raise", "return"):
        raise ValueError(f"errors must be 'raise' or 'return', got {errors!r}")
    if workers is None:
        from rsip.fast import worker_count

        workers = min(worker_count(), n)
    if isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= n:
        raise ValueError(f"workers must be an int from 1 to the number of chains ({n}), got {workers!r}")

    results: list = [None] * n
    with mujoco_messages() as caught, reporter(progress, n, desc="chains", unit="run", counts=True) as rep:

        def one(i: int):
            try:
                traj = chains[i]._simulate(t_final=t_final, controller=ctrls[i], **{**common, **opts[i]},
                                           messages=caught)
            except (RsipError, ValueError, ArithmeticError) as exc:
                return i, exc
            object.__setattr__(traj, "meta", {**traj.meta, "batch_index": i})
            return i, traj

        pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="rsip-chain")
        try:
            for i, res in pool.map(one, range(n)):
                results[i] = res
                rep.advance(1, "" if isinstance(res, ChainTrajectory) else f"run {i} failed")
        finally:  # Ctrl-C or an unexpected error: no new run starts; those running end their run
            pool.shutdown(wait=True, cancel_futures=True)
    if errors == "raise":
        for i, res in enumerate(results):
            if isinstance(res, BaseException):
                res.add_note(f"(run {i} of the batch of {n})")
                raise res
    return results
