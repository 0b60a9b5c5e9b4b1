"""Control of the R-SIP: the controller protocol (:mod:`rsip.control.base`), collocated partial
feedback linearisation (paper Section IV), the time-varying payloads and the hardware-like effects
around a controller (:mod:`rsip.control.hardware`)."""

from rsip.control.base import Controller
from rsip.control.hardware import Hardware
from rsip.control.payload import SigmoidPayload
from rsip.control.pfl import CollocatedPFL, ControllerLog, linear_error, lqr_gains
from rsip.control.robust import RobustPFL, robust_controller

__all__ = ["CollocatedPFL", "Controller", "ControllerLog", "Hardware", "RobustPFL", "SigmoidPayload", "linear_error",
           "lqr_gains", "robust_controller"]
