"""Plant specifications of a transfer study: a small text syntax for "which plant, which variant".

Syntax (one plant; a study takes a list, the CLI a comma-separated one)::

    KIND[:N][:FIELD=VALUE]...

* ``KIND``: a model of :mod:`rsip.registry` (``CP``, ``SP``, ``chain``; ``cp``, ``sp`` accepted).
* ``N``: the number of links of a chain (an integer >= 2; default
  :data:`rsip.mujoco.spec.DEFAULT_N_LINKS`); only for ``chain``.
* ``FIELD=VALUE``: a :class:`rsip.Params` field of the plant that differs from the design's
  (``J_r=0.01``, ``rho=0.1``, ``dm=0.3`` (a payload at the tip), ``tau_max=2``, ...).

Examples: ``"CP"``, ``"SP:rho=0.1"``, ``"chain:21"``, ``"chain:41:J_r=0.01"``,
``"chain:81:J_r=0.1:tau_max=5"``. Bad text raises ``ValueError`` naming the spec, the part and
what is valid.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from rsip.params import Params

__all__ = ["PlantSpec", "parse_plant", "parse_plants"]

_FIELDS = tuple(f.name for f in dataclasses.fields(Params))
_INT_FIELDS = ("n",)


@dataclass(frozen=True)
class PlantSpec:
    """One plant of a study: ``kind`` (a registry name), ``n_links`` (chains only, else None) and
    ``overrides`` (Params fields that differ from the design's, as ``((field, value), ...)``,
    sorted by field name). ``str(spec)`` is its canonical text (the row's ``plant``)."""

    kind: str
    n_links: int | None = None
    overrides: tuple[tuple[str, float], ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        object.__setattr__(self, "overrides", tuple(sorted(dict(self.overrides).items())))

    def __str__(self) -> str:
        parts = [self.kind] + ([str(self.n_links)] if self.n_links is not None else [])
        parts += [f"{k}={_fmt(v)}" for k, v in self.overrides]
        return ":".join(parts)

    @property
    def is_chain(self) -> bool:
        return self.kind == "chain"

    def params(self, base: Params) -> Params:
        """``base`` with this spec's overrides (validated by :class:`Params`; the message names the
        field and this spec)."""
        try:
            return base.replace(**dict(self.overrides))
        except ValueError as exc:
            raise ValueError(f"plant {str(self)!r}: {exc}") from None

    def build(self, base: Params):
        """The plant object on ``base`` with the overrides: a CP/SP model or a
        :class:`rsip.mujoco.Chain` of :attr:`n_links` links."""
        from rsip.registry import build_model

        p = self.params(base)
        if self.is_chain:
            return build_model("chain", p, **({} if self.n_links is None else {"n_links": self.n_links}))
        return build_model(self.kind, p)


def _fmt(v: float) -> str:
    if isinstance(v, int):
        return str(v)
    return "inf" if v == math.inf else f"{v:g}"


def parse_plant(text) -> PlantSpec:
    """A :class:`PlantSpec` from its text (see the module documentation); a PlantSpec is returned
    as it is. ``ValueError`` names the spec and the bad part."""
    if isinstance(text, PlantSpec):
        return text
    if not isinstance(text, str):
        raise ValueError(f"a plant spec must be a string like 'chain:41:J_r=0.01', got {text!r}")
    from rsip.registry import model_kind, model_names

    s = text.strip()
    if not s:
        raise ValueError("empty plant spec; give e.g. 'CP', 'SP', 'chain:21' or 'chain:41:J_r=0.01'")
    head, *rest = [t.strip() for t in s.split(":")]
    try:
        kind = model_kind(head)
    except ValueError:
        raise ValueError(f"plant {text!r}: unknown model {head!r}; valid: {', '.join(model_names())} "
                         "(e.g. 'chain:41:J_r=0.01')") from None
    n_links = None
    overrides: dict[str, float] = {}
    for i, tok in enumerate(rest):
        if not tok:
            raise ValueError(f"plant {text!r}: empty part between ':'")
        if "=" not in tok:
            if kind != "chain":
                raise ValueError(f"plant {text!r}: {tok!r} is not FIELD=VALUE ({kind} has no number of links; "
                                 "only 'chain:N' takes one)")
            if i != 0:
                raise ValueError(f"plant {text!r}: the number of links comes right after 'chain' ('chain:N:...')")
            try:
                n_links = int(tok)
            except ValueError:
                raise ValueError(f"plant {text!r}: the number of links must be an integer >= 2, got {tok!r}") from None
            if n_links < 2:
                raise ValueError(f"plant {text!r}: the number of links must be an integer >= 2, got {n_links}")
            continue
        key, val = (t.strip() for t in tok.split("=", 1))
        if key not in _FIELDS:
            raise ValueError(f"plant {text!r}: {key!r} is not a Params field; valid: {', '.join(_FIELDS)}")
        if key in overrides:
            raise ValueError(f"plant {text!r}: {key!r} given twice")
        try:
            overrides[key] = int(val) if key in _INT_FIELDS else float(val)
        except ValueError:
            what = "an integer" if key in _INT_FIELDS else "a number"
            raise ValueError(f"plant {text!r}: {key} must be {what}, got {val!r}") from None
        if key not in _INT_FIELDS and not (math.isfinite(overrides[key]) or key == "tau_max"):
            raise ValueError(f"plant {text!r}: {key} must be finite, got {val!r}")
    spec = PlantSpec(kind=kind, n_links=n_links, overrides=tuple(overrides.items()))
    spec.params(Params())  # range checks now (the message names the spec and the field)
    return spec


def parse_plants(texts) -> list[PlantSpec]:
    """:func:`parse_plant` of each entry of a list, or of a comma-separated string; at least one,
    no repeats."""
    if isinstance(texts, (str, PlantSpec)):
        texts = [t for t in texts.split(",")] if isinstance(texts, str) else [texts]
    try:
        texts = list(texts)
    except TypeError:
        raise ValueError(f"plants must be a list of plant specs or one comma-separated string (e.g. "
                         f"'CP,chain:21'), got {texts!r}") from None
    specs = [parse_plant(t) for t in texts]
    if not specs:
        raise ValueError("plants: give at least one plant (e.g. 'CP,chain:21')")
    seen = set()
    for s in specs:
        if str(s) in seen:
            raise ValueError(f"plants: {str(s)!r} given more than once")
        seen.add(str(s))
    return specs
