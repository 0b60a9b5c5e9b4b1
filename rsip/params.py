"""Physical parameters of the R-SIP, as frozen dataclasses in SI units.

Defaults are the paper's Section V values (Caradonna et al., RA-L 2024):
``L = 1 m, D = 0.1 m, m = 1 kg, k = 1 N m/rad, k_r = 0, beta = 0.1 N m s/rad,
beta_r = 0.5 N m s/rad``, gravity ``g = 9.81 m/s^2`` along ``-y`` (``phi = 0`` in eq. 12).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["DM_MAX", "Params", "PAPER", "validate_payload", "validate_range"]


def validate_range(
    name: str,
    value: Any,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
) -> float:
    """Check that ``value`` is a finite real number in the given interval.

    Returns it as a float; raises ``ValueError`` naming ``name`` and the valid range.
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        try:
            if isinstance(value, np.generic) and np.isrealobj(value) and not isinstance(value, np.bool_):
                value = float(value)
            else:
                raise TypeError
        except TypeError:
            raise ValueError(
                f"{name} must be a real number, got {value!r} of type {type(value).__name__}"
            ) from None
    value = float(value)
    lb = "(" if lo_open else "["
    rb = ")" if hi_open else "]"
    rng = f"{lb}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}{rb}"
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}; valid range {rng}")
    if lo is not None and (value < lo or (lo_open and value == lo)):
        raise ValueError(f"{name} = {value} is out of range; valid range {rng}")
    if hi is not None and (value > hi or (hi_open and value == hi)):
        raise ValueError(f"{name} = {value} is out of range; valid range {rng}")
    return value


DM_MAX = 1e6
"""Largest payload [kg] accepted anywhere (``Params.dm`` and every ``dm`` argument)."""


def validate_payload(dm: Any, *, name: str = "dm") -> float:
    """The one payload check: ``dm`` [kg] a finite real number in ``[0, DM_MAX]``.

    Used by :class:`Params` and by every analysis and planning function that takes a payload
    (a grasped object only adds mass). Returns it as a float; raises ``ValueError`` naming
    ``name``.
    """
    return validate_range(name, dm, lo=0.0, hi=DM_MAX)


@dataclass(frozen=True)
class Params:
    """R-SIP parameters (SI units, radians).

    Attributes:
      L: rod length [m].
      D: rod diameter (thickness) [m]; the tip mass is spread over the section, eq. (6).
      m: lumped tip mass [kg], the paper's ``rho = m delta(s - 1)``.
      k: bending stiffness coefficient of the soft segment [N m / rad], eq. (13).
      k_r: stiffness of the revolute base joint [N m / rad].
      beta: bending damping coefficient of the soft segment [N m s / rad], eq. (13).
      beta_r: damping of the revolute base joint [N m s / rad].
      g: gravitational acceleration [m / s^2].
      phi: inclination of gravity w.r.t. the inertial frame [rad], eq. (12); 0 means along -y.
      n: number of curvature coefficients (``n = 2``: affine curvature, the paper's case).
      rho: distributed line density of the rod [kg / m]; 0 is the paper's tip-mass model.
      dm: payload mass added at the tip [kg] (the grasped object, Section V-A).
      J_r: hub (rotor) inertia about the base axis [kg m^2], added to the base's mass-matrix entry
        ``M[0, 0]`` of CP and SP and set as the base hinge's armature on the MuJoCo chain; 0 is the
        paper's direct-drive base (a geared motor is typically 1e-3 to 1e-1).
      tau_max: motor torque limit [N m]: every plant saturates the commanded base torque to
        ``[-tau_max, tau_max]``; ``inf`` (default) is the paper's ideal motor.

    Use ``dataclasses.replace(p, m=1.3)`` for variants; every field is validated.
    """

    L: float = 1.0
    D: float = 0.1
    m: float = 1.0
    k: float = 1.0
    k_r: float = 0.0
    beta: float = 0.1
    beta_r: float = 0.5
    g: float = 9.81
    phi: float = 0.0
    n: int = 2
    rho: float = 0.0
    dm: float = 0.0
    J_r: float = 0.0
    tau_max: float = math.inf

    def __post_init__(self) -> None:
        checks = {
            "L": dict(lo=0.0, lo_open=True, hi=1e3),
            "D": dict(lo=0.0, hi=1e3),
            "m": dict(lo=0.0, hi=1e6),
            "k": dict(lo=0.0, hi=1e9),
            "k_r": dict(lo=0.0, hi=1e9),
            "beta": dict(lo=0.0, hi=1e9),
            "beta_r": dict(lo=0.0, hi=1e9),
            "g": dict(lo=0.0, hi=1e3),
            "phi": dict(lo=-math.pi, hi=math.pi),
            "rho": dict(lo=0.0, hi=1e6),
            "J_r": dict(lo=0.0, hi=1e6),
        }
        for name, kw in checks.items():
            object.__setattr__(self, name, validate_range(f"Params.{name}", getattr(self, name), **kw))
        object.__setattr__(self, "dm", validate_payload(self.dm, name="Params.dm"))
        tau_max = self.tau_max
        if not (isinstance(tau_max, (int, float, np.integer, np.floating)) and not isinstance(tau_max, bool)
                and tau_max > 0.0):
            raise ValueError(f"Params.tau_max must be a positive number [N m] (inf: no limit), got {tau_max!r}")
        object.__setattr__(self, "tau_max", float(tau_max))
        n = self.n
        if isinstance(n, (bool, np.bool_)) or not isinstance(n, (int, np.integer)) or not 1 <= n <= 8:
            raise ValueError(f"Params.n must be an integer in [1, 8], got {n!r}")
        object.__setattr__(self, "n", int(n))
        if self.m + self.dm + self.rho * self.L <= 0.0:
            raise ValueError(
                "Params: the rod has no mass (m + dm + rho * L must be > 0); set m or rho"
            )

    # Derived quantities (properties, never stored copies).
    @property
    def tip_mass(self) -> float:
        """Total lumped tip mass ``m + dm`` [kg]."""
        return self.m + self.dm

    @property
    def nq(self) -> int:
        """Number of generalized coordinates ``1 + n`` (base angle + curvature coefficients)."""
        return 1 + self.n

    @property
    def section_area(self) -> float:
        """Circular cross-section area ``A = pi D^2 / 4`` [m^2]."""
        return math.pi * self.D**2 / 4.0

    @property
    def second_moment(self) -> float:
        """Second moment of area ``J_y = J_z = pi D^4 / 64`` [m^4]."""
        return math.pi * self.D**4 / 64.0

    @property
    def youngs_modulus(self) -> float:
        """``E`` such that ``E J_z = k L`` [Pa] (SP's bending stiffness; paper: 0.2037 MPa).

        The CP elastic energy ``k/2 int_0^1 kappa(s)^2 ds`` in terms of the curvature per
        metre ``kappa_X = kappa / L`` is ``k L / 2 int_0^L kappa_X^2 dX``; hence ``E J = k L``.
        """
        if self.D == 0.0:
            raise ValueError("Params.D must be > 0 to define a Young's modulus")
        return self.k * self.L / self.second_moment

    @property
    def material_damping(self) -> float:
        """SP damping ``beta_SP`` with ``3 beta_SP J_z = beta L`` [Pa s] (paper: 0.0067906 MPa s)."""
        if self.D == 0.0:
            raise ValueError("Params.D must be > 0 to define a material damping")
        return self.beta * self.L / (3.0 * self.second_moment)

    def replace(self, **changes: Any) -> "Params":
        """``dataclasses.replace`` with validation of the new values."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)


PAPER = Params()
