"""Strain Parametrization (SP) of the R-SIP (paper Section III-B): see :mod:`rsip.models.sp.base`."""

from rsip.models.sp.base import (
    DEFAULT_REGULARIZATION,
    MODE_ALIASES,
    MODES,
    StrainModel,
    bending_stiffness_from_sp,
    cp_from_sp,
    cp_sp_scaling,
    damping_from_sp,
    material_damping_from_cp,
    params_from_sp,
    sp_from_cp,
    youngs_modulus_from_cp,
)

__all__ = [
    "DEFAULT_REGULARIZATION",
    "MODES",
    "MODE_ALIASES",
    "StrainModel",
    "bending_stiffness_from_sp",
    "cp_from_sp",
    "cp_sp_scaling",
    "damping_from_sp",
    "material_damping_from_cp",
    "params_from_sp",
    "sp_from_cp",
    "youngs_modulus_from_cp",
]
