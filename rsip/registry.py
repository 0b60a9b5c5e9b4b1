"""The model registry: one name per kind of model, read by the command line (``--model``), the
scenario files (``model = ...``) and the sweep files (``base.model``, a ``model`` axis).

==========  ===================================================================  ==========
name        model                                                                contract
==========  ===================================================================  ==========
``CP``      :class:`rsip.models.cp.CurvatureModel` (Section III-A)                yes
``SP``      :class:`rsip.models.sp.StrainModel` (Section III-B)                   yes
``chain``   :class:`rsip.mujoco.chain.Chain`, the MuJoCo reference chain         no
==========  ===================================================================  ==========

*contract*: the model is a :class:`rsip.models.base.DynamicsModel` (the dynamics contract, which
the zero-dynamics analysis, the planner and the controllers need); the chain is not.

Aliases: the lowercase ``cp`` and ``sp`` (the spelling of the first sweep files) are accepted
everywhere and mean ``CP`` and ``SP``; :func:`model_kind` turns either into the registry's name.

Importing this module imports no model (and not MuJoCo): each class is imported when it is
first built.

Adding a kind of model: add a :class:`ModelKind` to ``_KINDS`` (its class must take a
:class:`rsip.Params` as its first argument); the CLI, the scenarios and the sweeps then accept it.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

from rsip.params import Params

__all__ = ["ALIASES", "MODELS", "ModelKind", "build_model", "describe_models", "model_class", "model_kind",
           "model_names"]


@dataclass(frozen=True)
class ModelKind:
    """One kind of model: ``name``, a one-line ``description``, where its class lives (``module``,
    ``attr``: imported on first use), ``contract`` (a :class:`rsip.models.base.DynamicsModel`) and
    ``n_links`` (the constructor takes ``n_links`` and ``timestep``: the MuJoCo chain)."""

    name: str
    description: str
    module: str
    attr: str
    contract: bool
    n_links: bool = False


_KINDS = (
    ModelKind("CP", "Curvature Parametrization (Section III-A), rsip.models.cp.CurvatureModel",
              "rsip.models.cp", "CurvatureModel", contract=True),
    ModelKind("SP", "Strain Parametrization (Section III-B), rsip.models.sp.StrainModel",
              "rsip.models.sp", "StrainModel", contract=True),
    ModelKind("chain", "MuJoCo reference chain of n_links rigid links, rsip.mujoco.chain.Chain",
              "rsip.mujoco.chain", "Chain", contract=False, n_links=True),
)
MODELS: dict[str, ModelKind] = {k.name: k for k in _KINDS}
ALIASES: dict[str, str] = {"cp": "CP", "sp": "SP"}


def model_names(*, contract: bool | None = None) -> tuple[str, ...]:
    """The registry's names (in registry order); ``contract``: only those that are (True) or are not
    (False) a :class:`rsip.models.base.DynamicsModel`."""
    return tuple(k.name for k in _KINDS if contract is None or k.contract == contract)


def model_kind(name, *, what: str = "model", contract: bool | None = None) -> str:
    """The registry's name for ``name`` (a name or an alias).

    Raises:
      ValueError: ``name`` is not one of :func:`model_names` (``contract`` as there) or an alias
        of one; the message starts with ``what`` (e.g. ``"--model"``) and lists the valid names.
    """
    valid = model_names(contract=contract)
    canon = ALIASES.get(name, name) if isinstance(name, str) else None
    if canon not in valid:
        aliases = [a for a, n in ALIASES.items() if n in valid]
        extra = f" (or the aliases {', '.join(aliases)})" if aliases else ""
        if canon in MODELS:
            extra += (f"; {canon!r} is not a dynamics-contract model (rsip.models.base.DynamicsModel)"
                      if contract else f"; {canon!r} is a dynamics-contract model")
        raise ValueError(f"{what} must be one of {', '.join(valid)}{extra}, got {name!r}")
    return canon


def model_class(name) -> type:
    """The class of the model ``name`` (imported now); ``ValueError`` if its module cannot be
    imported (the message names the model and the import error)."""
    kind = MODELS[model_kind(name)]
    try:
        module = importlib.import_module(kind.module)
    except ImportError as exc:
        raise ValueError(f"model {kind.name!r} is not available ({exc})") from None
    return getattr(module, kind.attr)


def build_model(name, params: Params | None = None, *, n_links: int | None = None,
                timestep: float | None = None):
    """Build the model ``name`` (a name or an alias) on ``params`` (default ``Params()``).

    ``n_links`` and ``timestep`` [s] are the chain's (its defaults where None); they are an error
    for the other models.
    """
    kind = MODELS[model_kind(name)]
    params = Params() if params is None else params
    if not isinstance(params, Params):
        raise ValueError(f"params must be a Params, got {type(params).__name__}")  # noqa: TRY004 (bad input)
    cls = model_class(kind.name)
    if not kind.n_links:
        if n_links is not None or timestep is not None:
            raise ValueError(f"model {kind.name!r} takes no n_links or timestep (only 'chain' does)")
        return cls(params)
    kw = {k: v for k, v in (("n_links", n_links), ("timestep", timestep)) if v is not None}
    return cls(params, **kw)


def describe_models(*, contract: bool | None = None) -> str:
    """One line per model: ``NAME: description``."""
    return "\n".join(f"{k.name}: {k.description}" for k in _KINDS if contract is None or k.contract == contract)
