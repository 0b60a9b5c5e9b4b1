"""The controllers a transfer study runs on each plant: a registry of designs by name.

A *design* turns a plant and what was designed (:class:`Design`: the design model, the reference,
the gains) into a controller for that plant. The registry :data:`CONTROLLERS`:

* ``"exact"``: the plant's own exact collocated PFL (the best the paper's law can do there):
  :class:`rsip.control.CollocatedPFL` of the plant's own model on CP/SP, :class:`rsip.mujoco.ExactPFL`
  on a chain. It uses the plant's dynamics, so it is the reference row, not a transferable design.
* ``"paper"``: :class:`rsip.control.CollocatedPFL` of the design model (the paper's controller,
  designed on CP, run on every plant).
* ``"robust"``: :func:`rsip.control.robust_controller` of the design model, built for the study's
  ``control_period`` (:attr:`Design.control_period`; its own default, 1 ms, without one).

Adding a design: write ``f(plant, design) -> controller`` and add a :class:`ControllerDesign` to
:data:`CONTROLLERS`. A study also takes a plain callable ``factory(plant) -> controller`` (built
once per plant), for a controller that is not in the registry.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

__all__ = ["CONTROLLERS", "ControllerDesign", "Design", "controller_names", "resolve_controllers"]


@dataclass(frozen=True)
class Design:
    """What was designed, for one plant: ``model`` (the design model, dynamics contract),
    ``reference`` (``ref(t) -> (th, thd, thdd)``), ``kp``, ``kd`` (outer-loop gains [1/s^2], [1/s]),
    ``control_period`` (the study's zero-order hold [s]; None: the plant's default). A sampled
    design is built for ``control_period``: a controller sampled at another period than the one it
    runs under would break its design bounds (e.g. ``bandwidth <= 0.5 / control_period``)."""

    model: Any
    reference: Any
    kp: float
    kd: float
    control_period: float | None = None


@dataclass(frozen=True)
class ControllerDesign:
    """One entry of :data:`CONTROLLERS`: ``name``, ``description``, ``build(plant, design)``."""

    name: str
    description: str
    build: Callable[[Any, Design], Any]


def _exact(plant, design: Design):
    if hasattr(plant, "pfl_torque"):  # a rsip.mujoco.Chain: its own N-DoF exact PFL
        from rsip.mujoco import ExactPFL

        return ExactPFL(plant, reference=design.reference, kp=design.kp, kd=design.kd)
    from rsip.control import CollocatedPFL

    return CollocatedPFL(plant, reference=design.reference, kp=design.kp, kd=design.kd)


def _paper(plant, design: Design):
    from rsip.control import CollocatedPFL

    return CollocatedPFL(design.model, reference=design.reference, kp=design.kp, kd=design.kd)


def _robust_factory():
    """:func:`rsip.control.robust_controller`, or None in a version without it."""
    import rsip.control as control

    return getattr(control, "robust_controller", None)


def _robust(plant, design: Design):
    make = _robust_factory()
    if make is None:
        raise ValueError("controller 'robust' needs rsip.control.robust_controller, which this version "
                         "of rsip does not have")
    # built for the study's hold: its observer, reference model and bandwidth bound depend on it
    extra = {} if design.control_period is None else {"control_period": design.control_period}
    return make(design.model, reference=design.reference, kp=design.kp, kd=design.kd, **extra)


CONTROLLERS: dict[str, ControllerDesign] = {c.name: c for c in (
    ControllerDesign("exact", "the plant's own exact collocated PFL (CP/SP: CollocatedPFL of the plant's "
                     "model; chain: rsip.mujoco.ExactPFL)", _exact),
    ControllerDesign("paper", "CollocatedPFL of the design model (the paper's controller)", _paper),
    ControllerDesign("robust", "rsip.control.robust_controller of the design model, sampled at the study's "
                     "control period (default 1 ms)", _robust),
)}


def controller_names() -> tuple[str, ...]:
    """The registry's names (``"robust"`` only where :func:`rsip.control.robust_controller` exists)."""
    return tuple(n for n in CONTROLLERS if n != "robust" or _robust_factory() is not None)


def resolve_controllers(controllers) -> list[tuple[str, Callable[[Any, Design], Any]]]:
    """``[(label, build(plant, design))]`` from a name, a callable ``factory(plant)``, a list of
    them, or a mapping ``{label: name or factory}``. ``ValueError`` names a bad entry and the valid
    names; labels must be unique."""
    if isinstance(controllers, str) or callable(controllers):
        controllers = [controllers]
    if isinstance(controllers, dict):
        items = list(controllers.items())
    else:
        try:
            entries = list(controllers)
        except TypeError:
            raise ValueError(f"controllers must be a name ({', '.join(controller_names())}), a callable "
                             f"factory(plant) -> controller, or a list or dict of them; got {controllers!r}") from None
        items = [(None, c) for c in entries]
    if not items:
        raise ValueError(f"controllers: give at least one (valid names: {', '.join(controller_names())})")
    out: list[tuple[str, Callable]] = []
    for label, c in items:
        if isinstance(c, str):
            name = c.strip()
            if name not in controller_names():
                raise ValueError(f"unknown controller {c!r}; valid: {', '.join(controller_names())} "
                                 "(or a callable factory(plant) -> controller)")
            out.append((label or name, CONTROLLERS[name].build))
        elif callable(c):
            out.append((label or getattr(c, "__name__", "custom"), _plain(c)))
        else:
            raise ValueError(f"controller {label or c!r}: must be a name ({', '.join(controller_names())}) or a "
                             f"callable factory(plant) -> controller, got {type(c).__name__}")
    return unique_labels(out, "controllers")


def unique_labels(out: list[tuple[str, Any]], what: str) -> list[tuple[str, Any]]:
    """``out`` (``(label, item)`` pairs) unchanged, or ValueError naming the labels given twice."""
    labels = [lab for lab, _ in out]
    dup = sorted({lab for lab in labels if labels.count(lab) > 1})
    if dup:
        raise ValueError(f"{what}: label(s) {dup} given more than once (use a dict {{label: ...}})")
    return out


def _plain(factory):
    def build(plant, design: Design):
        return factory(plant)

    return build
