"""The MuJoCo reference chain of the R-SIP (generated with ``mujoco.MjSpec``).

Modules, lowest first: :mod:`~rsip.mujoco.spec` (the model as an ``MjSpec``),
:mod:`~rsip.mujoco.statics` (equilibria and the blue-sky angle, functions of a chain),
:mod:`~rsip.mujoco.measurement` (what a controller on the chain sees), :mod:`~rsip.mujoco.chain`
(the runtime :class:`Chain`), :mod:`~rsip.mujoco.pfl` (the exact PFL
controller), :mod:`~rsip.mujoco.batch` (many runs at once), :mod:`~rsip.mujoco.files` (the
generated files of ``models/``) and
:mod:`~rsip.mujoco.bench` (the benchmark run).

Inside this package ``import mujoco`` is the absolute import of the real MuJoCo package.
"""

from rsip.mujoco.batch import simulate_batch
from rsip.mujoco.bench import benchmark_run, realtime_factor
from rsip.mujoco.chain import Chain, ChainTrajectory, RolloutResult, open_loop_rollout
from rsip.mujoco.files import CHAIN_FILE, SCENE_FILE, write_models
from rsip.mujoco.measurement import Measurement
from rsip.mujoco.pfl import ExactPFL
from rsip.mujoco.spec import DEFAULT_N_LINKS, DEFAULT_TIMESTEP, build_spec, scene_spec
from rsip.mujoco.statics import ChainEquilibrium

__all__ = [
    "CHAIN_FILE",
    "DEFAULT_N_LINKS",
    "DEFAULT_TIMESTEP",
    "SCENE_FILE",
    "Chain",
    "ChainEquilibrium",
    "ChainTrajectory",
    "ExactPFL",
    "Measurement",
    "RolloutResult",
    "benchmark_run",
    "build_spec",
    "open_loop_rollout",
    "realtime_factor",
    "scene_spec",
    "simulate_batch",
    "write_models",
]
