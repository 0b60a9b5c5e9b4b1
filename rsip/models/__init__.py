from rsip.models.base import DynamicsModel
from rsip.models.cp import CurvatureModel
from rsip.models.sp import StrainModel

__all__ = ["CurvatureModel", "DynamicsModel", "StrainModel"]
