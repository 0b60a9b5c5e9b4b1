from rsip.models.base import DynamicsModel
from rsip.models.cp import CurvatureModel

__all__ = ["CurvatureModel", "DynamicsModel"]
