"""The chain's own exact collocated PFL as a controller object.

:class:`ExactPFL` is the controller of eq. (44)-(45) computed on the chain's full N-DoF
dynamics (:meth:`rsip.mujoco.Chain.pfl_torque`), with the PD outer loop of eq. (45) on the base
angle. It is passed like any other controller::

    simulate(chain, t_final=60.0, controller=ExactPFL(chain, reference=step_reference(), kp=10, kd=4.58))

It needs the chain's MuJoCo state after ``mj_step1``, which only the chain's own driver has, so
it drives exactly the chain it was built for: :meth:`chain_form` gives that driver the
reference and gains; on any other plant it refuses with a clear error.

It uses the chain's full state, so the ``measurement`` of :meth:`rsip.mujoco.Chain.simulate`
(fit order, sensor noise) does not apply to it and is ignored; a ``control_period`` holds its
torque like any other controller's, and the motor's ``tau_max`` saturates it.
"""

from __future__ import annotations

from rsip.params import validate_range

__all__ = ["ExactPFL"]


class ExactPFL:
    """Exact collocated PFL (eq. 44) of ``chain`` with the outer loop of eq. (45),
    ``v = thdd_d + kd (thd_d - thd_r) + kp (th_d - th_r)``.

    Args:
      chain: the :class:`rsip.mujoco.Chain` it drives.
      reference: ``ref(t) -> (th_d, thd_d, thdd_d)`` (the references of :mod:`rsip.references`).
      kp, kd: outer-loop gains [1/s^2], [1/s] (>= 0).

    Attributes:
      breakpoints: the reference's times of discontinuity, if it has any.
    """

    def __init__(self, chain, *, reference, kp: float, kd: float) -> None:
        if not hasattr(chain, "pfl_torque"):
            raise ValueError(f"ExactPFL needs a rsip.mujoco.Chain, got {type(chain).__name__}")
        if not callable(reference):
            raise ValueError("reference must be a callable ref(t) -> (th, thd, thdd)")
        self.chain = chain
        self.reference = reference
        self.kp = validate_range("kp", kp, lo=0.0, hi=1e9)
        self.kd = validate_range("kd", kd, lo=0.0, hi=1e9)
        self.breakpoints = tuple(getattr(reference, "breakpoints", ()))

    def __repr__(self) -> str:
        return f"ExactPFL({self.chain!r}, kp={self.kp:g}, kd={self.kd:g})"

    def chain_form(self, chain) -> tuple:
        """``(reference, kp, kd)`` for the driver of ``chain``; ValueError for another chain."""
        if chain is not self.chain:
            raise ValueError(
                f"this ExactPFL was built for {self.chain!r}; it cannot drive {chain!r} "
                "(build one per chain: the exact PFL uses that chain's own dynamics)"
            )
        return self.reference, self.kp, self.kd

    def __call__(self, t, q, qd):
        raise ValueError(
            "ExactPFL is computed from the MuJoCo chain's full state and drives only its own chain "
            f"({self.chain!r}); for a CP/SP plant use rsip.control.CollocatedPFL"
        )
