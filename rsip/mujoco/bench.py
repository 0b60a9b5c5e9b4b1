"""The chain's benchmark run (:func:`benchmark_run`) and its real-time factor
(``scripts/chain_convergence.py`` tabulates them)."""

from __future__ import annotations

import math

from rsip.mujoco.chain import Chain, ChainTrajectory

__all__ = ["benchmark_run", "realtime_factor"]


def benchmark_run(
    chain: Chain, *, t_sim: float = 2.0, pfl: bool = True, kp: float = 25.0, kd: float = 10.0
) -> ChainTrajectory:
    """The benchmark's run of :meth:`rsip.mujoco.Chain.simulate` (output every 10 ms): the exact PFL tracking
    ``sin(t)`` (``pfl=True``) or open loop from a leaning rod. Its ``meta`` holds ``wall_s``,
    ``cpu_s`` and the real-time factors."""
    if pfl:
        return chain.simulate(
            t_final=t_sim, kp=kp, kd=kd, reference=lambda t: (math.sin(t), math.cos(t), -math.sin(t))
        )
    return chain.simulate(t_final=t_sim, q0=[0.5] + [0.0] * chain.params.n)


def realtime_factor(chain: Chain, *, t_sim: float = 2.0, pfl: bool = True, cpu: bool = False) -> float:
    """Simulated seconds per wall second of :func:`benchmark_run` (``cpu``: per second of this
    process's CPU time, less sensitive to a shared machine)."""
    meta = benchmark_run(chain, t_sim=t_sim, pfl=pfl).meta
    return float(meta["realtime_factor_cpu" if cpu else "realtime_factor"])
