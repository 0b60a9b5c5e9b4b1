"""The compiled code's data has names: kernel data, the closed loop's context and a controller's
compiled law (rsip.fast.layout, rsip.control.base.CompiledLaw)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from rsip.control import CollocatedPFL
from rsip.control.base import CompiledLaw
from rsip.control.robust import robust_controller
from rsip.fast import layout
from rsip.models.cp import CurvatureModel
from rsip.models.sp import StrainModel
from rsip.params import Params
from rsip.references import StepReference

ROOT = Path(__file__).resolve().parents[1] / "rsip"
ROD = Params(L=0.7, m=0.2, k=0.5, J_r=0.0025, dm=0.04)


@pytest.mark.parametrize("cls", [CurvatureModel, StrainModel])
def test_the_hub_inertia_has_its_own_field(cls):
    """The packed data carries J_r in ``hub_inertia`` and nowhere else: changing J_r changes that
    field only, and the compiled mass matrix differs from the J_r = 0 one by J_r at [0, 0]."""
    a = cls(ROD).regularized.compiled_kernel()
    b = cls(ROD.replace(J_r=0.0)).regularized.compiled_kernel()
    assert isinstance(a, layout.KernelForm) and isinstance(a.data, layout.KernelData)
    assert a.data.hub_inertia == ROD.J_r and b.data.hub_inertia == 0.0
    for x, y in zip(a.data[:8], b.data[:8]):
        np.testing.assert_array_equal(x, y)
    from rsip.fast import closed_loop

    nq = int(a.data.I[0])
    q, qd = np.linspace(0.4, -0.3, nq), np.linspace(0.1, -0.1, nq)
    A, Z = np.eye(nq)[:, :1], np.zeros((nq, nq))
    out_a, out_b = np.zeros(nq), np.zeros(nq)
    assert closed_loop.forward_single(a.kind, a.data, q, qd, np.ones(1), 0.0, A, Z, Z, out_a) == 0
    assert closed_loop.forward_single(b.kind, b.data, q, qd, np.ones(1), 0.0, A, Z, Z, out_b) == 0
    assert not np.allclose(out_a, out_b)  # the field is read: the hub inertia changes the motion


def test_controllers_give_a_typed_compiled_law():
    model = CurvatureModel(ROD)
    ref = StepReference(0.8, 0.5)
    pfl = CollocatedPFL(model, reference=ref, kp=20.0, kd=8.0).compiled_form(model.regularized)
    rob = robust_controller(model, reference=ref, kp=20.0, kd=8.0).compiled_form(model.regularized)
    for form, law in ((pfl, "collocated_pfl"), (rob, "robust_pfl")):
        assert isinstance(form, CompiledLaw) and form.law == law
        assert isinstance(form.model, layout.KernelForm)
        g = form.gains()
        assert g.shape == (layout.CF_GAINS.stop - layout.CF_GAINS.start,)
        assert (g[layout.CF_KP], g[layout.CF_KD]) == (20.0, 8.0)
    assert rob.on_state is not None and pfl.on_finish is not None


def test_the_compiled_contexts_are_named():
    """The context the compiled backend builds and the chain's are LawContexts whose kinds say
    which law runs; the slots of ``cf`` hold what their names say."""
    from rsip.fast.chain_loop import chain_plan
    from rsip.sim.compiled import _ctx, compiled_plan

    model = CurvatureModel(ROD)
    ctrl = CollocatedPFL(model, reference=StepReference(0.8, 0.5), kp=20.0, kd=8.0)
    ctx = _ctx(compiled_plan(model, controller=ctrl))
    assert isinstance(ctx, layout.LawContext) and isinstance(ctx.kinds, layout.Kinds)
    assert (ctx.kinds.law, ctx.kinds.ctrl_same, ctx.kinds.nq) == (1, 1, model.nq)
    assert ctx.cf[layout.CF_KP] == 20.0 and ctx.cf[layout.CF_KD] == 8.0
    assert ctx.cf[layout.CF_DM] == ROD.dm and ctx.cf[layout.CF_TAU_MAX] == ROD.tau_max
    assert ctx.plant.hub_inertia == ROD.J_r
    np.testing.assert_array_equal(ctx.mats[layout.MAT_K], model.regularized.stiffness_matrix())
    chain = chain_plan(ctrl, 3).ctx
    assert isinstance(chain, layout.LawContext) and chain.kinds.ctrl_same == 0
    assert chain.cf[layout.CF_KP] == 20.0


def test_no_positional_slots_in_the_package():
    """No source file of rsip indexes the compiled context, its kinds or its float slots by a
    literal position (the names of rsip.fast.layout instead)."""
    pattern = re.compile(r"\b(ctx|kinds|cf|log_stats)\[\d")
    hits = [f"{path.relative_to(ROOT.parent)}:{i}: {line.strip()}"
            for path in sorted(ROOT.rglob("*.py")) for i, line in enumerate(path.read_text().splitlines(), 1)
            if pattern.search(line)]
    assert not hits, "\n".join(hits)
