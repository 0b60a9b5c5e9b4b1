"""One driver for every plant: ``rsip.simulate`` runs CP, SP and the MuJoCo chain, with the
CP-designed collocated PFL or the chain's own exact PFL as controller objects."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rsip import CurvatureModel, Params, simulate
from rsip.control import CollocatedPFL
from rsip.mujoco import Chain, ChainTrajectory, ExactPFL
from rsip.references import step_reference
from rsip.sim import Trajectory

PAPER = Params()


def test_exact_pfl_object_is_the_chains_reference_path():
    chain = Chain(PAPER, 11)
    ref = step_reference(t_step=0.2)
    a = simulate(chain, t_final=1.0, controller=ExactPFL(chain, reference=ref, kp=10.0, kd=4.0), dt_out=0.05)
    b = chain.simulate(t_final=1.0, reference=ref, kp=10.0, kd=4.0, dt_out=0.05)
    assert isinstance(a, Trajectory) and isinstance(a, ChainTrajectory)
    assert np.array_equal(a.qpos, b.qpos) and np.array_equal(a.tau, b.tau)
    assert a.meta["input"] == "exact PFL" and a.meta["backend"] == "mujoco"
    assert a.meta["steps"] == 1000


def test_cp_designed_pfl_drives_the_chain_through_the_same_function():
    chain = Chain(PAPER, 21)
    cp = CurvatureModel(PAPER)
    x0 = np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
    ctrl = CollocatedPFL(cp, reference=step_reference(t_step=0.5), kp=10.0, kd=math.sqrt(21.0))
    a = simulate(chain, t_final=0.5, x0=x0, controller=ctrl, dt_out=0.05)
    b = chain.simulate(t_final=0.5, q0=x0[:3], qd0=x0[3:], controller=ctrl, dt_out=0.05)
    assert np.array_equal(a.qpos, b.qpos)
    assert a.meta["input"] == "controller"
    assert a.q.shape == (11, 3) and np.all(np.isfinite(a.q))
    # the chain starts from the CP shape sampled at its joints
    assert np.allclose(a.qpos[0], chain.qpos_from_reduced(x0[:3]))


def test_chain_x0_as_joint_state_and_default():
    chain = Chain(PAPER, 6)
    qpos0 = np.linspace(0.1, 0.3, 6)
    a = simulate(chain, t_final=0.1, x0=np.concatenate([qpos0, np.zeros(6)]), dt_out=0.05)
    assert np.allclose(a.qpos[0], qpos0)
    b = simulate(chain, t_final=0.1, dt_out=0.05)
    assert np.allclose(b.qpos, 0.0)  # straight and upright is an equilibrium
    with pytest.raises(ValueError, match="x0 for Chain"):
        simulate(chain, t_final=0.1, x0=np.zeros(5))


def test_exact_pfl_refuses_other_plants_and_other_chains():
    chain, other = Chain(PAPER, 6), Chain(PAPER, 8)
    pfl = ExactPFL(chain, reference=step_reference(), kp=1.0, kd=1.0)
    with pytest.raises(ValueError, match="built for"):
        simulate(other, t_final=0.1, controller=pfl)
    with pytest.raises(ValueError, match="drives only its own chain"):
        simulate(CurvatureModel(PAPER), t_final=0.1, x0=np.zeros(6), controller=pfl, backend="reference")
    with pytest.raises(ValueError, match="Chain"):
        ExactPFL(CurvatureModel(PAPER), reference=step_reference(), kp=1.0, kd=1.0)
    with pytest.raises(ValueError, match="kp"):
        ExactPFL(chain, reference=step_reference(), kp=-1.0, kd=1.0)


def test_options_that_do_not_apply_to_the_chain_are_refused():
    chain = Chain(PAPER, 6)
    with pytest.raises(ValueError, match="t0"):
        simulate(chain, t_final=0.1, t0=0.05)
    with pytest.raises(ValueError, match="events"):
        simulate(chain, t_final=0.1, events=[lambda t, x: x[0]])


def test_default_x0_for_the_analytic_models():
    cp = CurvatureModel(PAPER)
    tr = simulate(cp, t_final=0.2, dt_out=0.1)
    assert np.allclose(tr.x, 0.0, atol=1e-12)  # the upright straight rod is an equilibrium
