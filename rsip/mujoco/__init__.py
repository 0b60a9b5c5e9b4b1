"""The MuJoCo reference chain of the R-SIP (generated with ``mujoco.MjSpec``).

Inside this package ``import mujoco`` is the absolute import of the real MuJoCo package.
"""

from rsip.mujoco.chain import (
    CHAIN_FILE,
    DEFAULT_N_LINKS,
    DEFAULT_TIMESTEP,
    SCENE_FILE,
    Chain,
    ChainEquilibrium,
    ChainTrajectory,
    RolloutResult,
    benchmark_run,
    build_spec,
    open_loop_rollout,
    realtime_factor,
    scene_spec,
    write_models,
)
from rsip.mujoco.pfl import ExactPFL

__all__ = [
    "CHAIN_FILE",
    "DEFAULT_N_LINKS",
    "DEFAULT_TIMESTEP",
    "SCENE_FILE",
    "Chain",
    "ChainEquilibrium",
    "ChainTrajectory",
    "ExactPFL",
    "RolloutResult",
    "benchmark_run",
    "build_spec",
    "open_loop_rollout",
    "realtime_factor",
    "scene_spec",
    "write_models",
]
