"""Snap detection and the snap-based pick-and-place planner (paper Section V-A)."""

from rsip.planning.calibrate import FoldCalibration, calibrate_fold, calibrated_plan, plant_rest_state
from rsip.planning.pick_place import (
    PickPlacePlan,
    PickPlaceResult,
    equilibrium_state,
    plan_pick_and_place,
    reachable_tips,
    run_pick_and_place,
    stable_equilibria,
    track_branch,
)
from rsip.planning.snap import SnapEvent, branch_labels, detect_snaps

__all__ = [
    "FoldCalibration",
    "PickPlacePlan",
    "PickPlaceResult",
    "SnapEvent",
    "branch_labels",
    "calibrate_fold",
    "calibrated_plan",
    "detect_snaps",
    "equilibrium_state",
    "plan_pick_and_place",
    "plant_rest_state",
    "reachable_tips",
    "run_pick_and_place",
    "stable_equilibria",
    "track_branch",
]
