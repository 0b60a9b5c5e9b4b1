"""Control of the R-SIP: collocated partial feedback linearisation (paper Section IV)."""

from rsip.control.pfl import CollocatedPFL, ControllerLog, linear_error, lqr_gains

__all__ = ["CollocatedPFL", "ControllerLog", "linear_error", "lqr_gains"]
