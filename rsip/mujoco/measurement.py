"""What a controller on the chain measures: :class:`Measurement`.

A controller designed on a reduced model (CP, SP) sees the chain through a fit: the base angle
and the least-squares curvature coefficients of order ``n`` of the hinge angles
(:meth:`rsip.mujoco.Chain.reduced_coordinates`), and the same fit of the joint velocities, plus,
optionally, Gaussian sensor noise from a seeded generator. The fit is expressed in the controller
model's own coordinates (:meth:`Measurement.fit_matrix`): the paper's monomial CP coefficients for
a monomial CP, the Legendre ones for ``CurvatureModel(..., basis="legendre")``, per-metre strains
for SP (``L != 1``); the least-squares polynomial is the same in every basis. The chain's exact PFL does not use a
measurement: it is computed from the full MuJoCo state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Measurement"]


@dataclass(frozen=True)
class Measurement:
    """The reduced state a controller on the chain sees.

    Args:
      n: order of the curvature fit (the controller then gets ``1 + n`` coordinates); ``None``:
        the controller's model's ``params.n`` when it has ``.model.params``, else the chain's.
      noise_q, noise_qd: standard deviations [rad], [rad/s] of the Gaussian noise added to every
        measured coordinate and velocity (``0``: none).
      seed: seed of the ``numpy.random.default_rng`` of the noise; one generator per run, drawn
        once per control sample, ``q`` noise then ``qd`` noise, so the same seed gives the same run.
    """

    n: int | None = None
    noise_q: float = 0.0
    noise_qd: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.n is not None:
            if isinstance(self.n, bool) or not isinstance(self.n, (int, np.integer)) or self.n < 1:
                raise ValueError(
                    f"Measurement.n must be None or an integer >= 1 (the fit order), got {self.n!r}"
                )
            object.__setattr__(self, "n", int(self.n))
        for name in ("noise_q", "noise_qd"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not (
                math.isfinite(v) and v >= 0.0
            ):
                raise ValueError(f"Measurement.{name} must be a finite standard deviation >= 0, got {v!r}")
            object.__setattr__(self, name, float(v))
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"Measurement.seed must be an integer >= 0, got {self.seed!r}")
        object.__setattr__(self, "seed", int(self.seed))

    @property
    def noisy(self) -> bool:
        """Whether any noise is added."""
        return self.noise_q > 0.0 or self.noise_qd > 0.0

    def order(self, controller, chain_n: int) -> int:
        """The fit order for ``controller`` on a chain whose own order is ``chain_n``: the
        controller's model's ``nq - 1`` (its ``params.n`` for a model without ``nq``)."""
        if self.n is not None:
            return self.n
        model = getattr(controller, "model", None)
        n = getattr(model, "nq", None)
        n = n - 1 if isinstance(n, (int, np.integer)) else getattr(getattr(model, "params", None), "n", None)
        if isinstance(n, (int, np.integer)) and not isinstance(n, bool) and n >= 1:
            return int(n)
        return int(chain_n)

    def fit_matrix(self, chain, controller, n: int) -> np.ndarray:
        """The fit ``(n, N - 1)`` from the chain's hinge angles to the bending coordinates of the
        controller's model: the chain's monomial least-squares fit (:meth:`rsip.mujoco.Chain.
        fit_matrix`), mapped by the model's ``cp_coordinate_map()`` ``T`` (``q_CP = T q``, so the
        fit is ``T_b^-1 fit_CP`` with ``T_b`` its bending block). The chain's own monomial fit for
        a controller without a model, a model that does not state its coordinates, or another order."""
        fit = chain.fit_matrix(n)
        ask = getattr(getattr(controller, "model", None), "cp_coordinate_map", None)
        T = ask() if callable(ask) else None
        if T is None:
            return fit
        T = np.asarray(T, dtype=float)
        if T.shape != (n + 1, n + 1) or np.any(T[0, 1:] != 0.0) or np.any(T[1:, 0] != 0.0) or T[0, 0] != 1.0:
            return fit
        if np.array_equal(T, np.eye(n + 1)):
            return fit
        return np.ascontiguousarray(np.linalg.solve(T[1:, 1:], fit))

    def noise(self, n_samples: int, nq: int) -> np.ndarray | None:
        """The noise of a run, ``(n_samples, 2, nq)``: row ``k`` is ``[dq, dqd]`` of sample ``k``;
        ``None`` without noise."""
        if not self.noisy:
            return None
        rng = np.random.default_rng(self.seed)
        out = rng.standard_normal((n_samples, 2, nq))
        out[:, 0] *= self.noise_q
        out[:, 1] *= self.noise_qd
        return out
