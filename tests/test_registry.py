"""The model registry (rsip.registry) and its three users: the command line, the scenario files
and the sweep files accept exactly its names (and aliases), and reject any other naming the valid
ones."""

from __future__ import annotations

import subprocess
import sys

import pytest

from rsip import references
from rsip.params import Params
from rsip.registry import ALIASES, MODELS, build_model, describe_models, model_class, model_kind, model_names

CONTRACT = model_names(contract=True)
BAD_NAMES = ["XX", "Cp", "", "CHAIN", None, 3]


def test_names_and_aliases():
    assert model_names() == ("CP", "SP", "chain")
    assert CONTRACT == ("CP", "SP")
    assert model_names(contract=False) == ("chain",)
    assert set(ALIASES.values()) <= set(MODELS)
    for name in model_names():
        assert model_kind(name) == name
    for alias, name in ALIASES.items():
        assert model_kind(alias) == name
    assert len(describe_models().splitlines()) == len(MODELS)


@pytest.mark.parametrize("bad", BAD_NAMES)
def test_unknown_name_lists_the_valid_ones(bad):
    with pytest.raises(ValueError, match=r"^--model must be one of CP, SP, chain \(or the aliases cp, sp\), got"):
        model_kind(bad, what="--model")


def test_a_name_outside_the_selection_says_why():
    with pytest.raises(ValueError, match="one of CP, SP .*'chain' is not a dynamics-contract model"):
        model_kind("chain", contract=True)


def test_importing_the_registry_imports_no_model():
    # (the rsip package itself imports the CP/SP models; MuJoCo comes only with the chain)
    code = ("import sys, rsip.registry; bad = [m for m in ('mujoco', 'rsip.mujoco', 'rsip.mujoco.chain') "
            "if m in sys.modules]; print(bad); sys.exit(1 if bad else 0)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)
    assert res.returncode == 0, res.stdout + res.stderr


def test_build_model_makes_each_kind():
    from rsip.models.base import DynamicsModel

    p = Params(k=1.3)
    for name in CONTRACT:
        m = build_model(name, p)
        assert isinstance(m, model_class(name)) and isinstance(m, DynamicsModel)
        assert m.params == p
    chain = build_model("chain", p, n_links=5)
    assert isinstance(chain, model_class("chain")) and not isinstance(chain, DynamicsModel)
    assert chain.n_links == 5
    assert isinstance(build_model("cp"), model_class("CP"))  # an alias, default Params
    with pytest.raises(ValueError, match="takes no n_links"):
        build_model("CP", p, n_links=5)
    with pytest.raises(ValueError, match="params must be a Params"):
        build_model("CP", {"k": 1.0})


# --- the three users ------------------------------------------------------------------------
def test_cli_accepts_exactly_the_contract_models(capsys):
    from rsip.cli import _model_name, main

    for name in CONTRACT:
        assert _model_name(name) == name
    for alias, name in ALIASES.items():
        assert _model_name(alias) == name
    for bad in ["chain", "XX"]:
        with pytest.raises(ValueError, match="--model must be one of CP, SP"):
            _model_name(bad)
    assert main(["equilibria", "--model", "XX", "--out", "never_created_by_this_test"]) == 2
    err = capsys.readouterr().err
    assert "--model must be one of CP, SP (or the aliases cp, sp), got 'XX'" in err


def scenario(model) -> dict:
    return {"name": "x", "model": model, "reference": {"kind": "constant"}}


def test_scenario_accepts_exactly_the_contract_models():
    from rsip.scenario import _MODELS, scenario_from_dict

    assert _MODELS == CONTRACT
    for name in CONTRACT:
        assert scenario_from_dict(scenario(name)).model == name
    for alias, name in ALIASES.items():
        assert scenario_from_dict(scenario(alias)).model == name
    for bad in ["chain", "XX"]:
        with pytest.raises(ValueError, match="s.toml: 'model' must be one of CP, SP"):
            scenario_from_dict(scenario(bad), where="s.toml")


def test_sweep_accepts_exactly_the_registry_models():
    from rsip.sweep import MODEL_KINDS, RECORDERS, parse_spec

    assert MODEL_KINDS == model_names()
    spec = {"name": "m", "record": ["theta_star"], "axes": [{"name": "dm", "values": [0.0]}]}
    for name in [*model_names(), *ALIASES]:
        assert parse_spec({**spec, "base": {"model": name}}).model == model_kind(name)
    with pytest.raises(ValueError, match="'base.model' must be one of CP, SP, chain"):
        parse_spec({**spec, "base": {"model": "XX"}})
    with pytest.raises(ValueError, match="'values': a model must be one of CP, SP, chain"):
        parse_spec({**spec, "axes": [{"name": "model", "values": ["CP", "fem"]}]})
    for rec in RECORDERS.values():
        assert set(rec.kinds) <= set(model_names())


def test_scenario_reference_kinds_are_those_of_rsip_references():
    from rsip.scenario import _REFERENCE_ARGS, scenario_from_dict

    kinds = {n.removesuffix("_reference") for n in references.__all__ if n.endswith("_reference")}
    assert set(_REFERENCE_ARGS) == kinds and "ramp" in kinds
    ramp = {"name": "r", "reference": {"kind": "ramp", "start": 0.0, "end": 1.0, "t_start": 2.0}}
    ref = scenario_from_dict(ramp).build_reference()
    assert isinstance(ref, references.RampReference) and ref.t_end == pytest.approx(12.0)
    with pytest.raises(ValueError, match="a ramp reference needs 'reference.t_start'"):
        scenario_from_dict({"name": "r", "reference": {"kind": "ramp", "start": 0.0, "end": 1.0}})
    with pytest.raises(ValueError, match="'reference.kind' must be one of .*'ramp'"):
        scenario_from_dict({"name": "r", "reference": {"kind": "saw"}})
