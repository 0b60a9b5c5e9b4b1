"""Control of the R-SIP: the controller protocol (:mod:`rsip.control.base`), collocated partial
feedback linearisation (paper Section IV) and the time-varying payloads."""

from rsip.control.base import Controller
from rsip.control.payload import SigmoidPayload
from rsip.control.pfl import CollocatedPFL, ControllerLog, linear_error, lqr_gains
from rsip.control.robust import RobustPFL, robust_controller

__all__ = ["CollocatedPFL", "Controller", "ControllerLog", "RobustPFL", "SigmoidPayload", "linear_error", "lqr_gains",
           "robust_controller"]
