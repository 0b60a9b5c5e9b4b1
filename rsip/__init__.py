"""rsip: model, analysis and control of the R-Soft Inverted Pendulum (Caradonna et al., RA-L 2024)."""

import os

# MuJoCo picks its GL backend once, at its first import: make off-screen EGL the default before
# any submodule imports mujoco (a user's explicit MUJOCO_GL wins).
os.environ.setdefault("MUJOCO_GL", "egl")

from rsip.errors import NoFoldError, NumericalError, RsipError, SimulationError
from rsip.models.base import DynamicsModel
from rsip.models.cp import CurvatureModel
from rsip.models.sp import StrainModel
from rsip.params import PAPER, Params
from rsip.sim import Trajectory, simulate
from rsip.statics import StaticEquilibrium, blue_sky_angle, equilibria

__all__ = [
    "PAPER",
    "CurvatureModel",
    "DynamicsModel",
    "NoFoldError",
    "NumericalError",
    "Params",
    "RsipError",
    "SimulationError",
    "StaticEquilibrium",
    "StrainModel",
    "Trajectory",
    "blue_sky_angle",
    "equilibria",
    "simulate",
]
__version__ = "0.1.0"
