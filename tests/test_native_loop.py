"""The chain's native closed loop (:func:`rsip.fast.chain_loop.run_steps`: MuJoCo stepped from
compiled code) against the Python loop that steps MuJoCo through its bindings: the same trajectory
bit for bit in every mode (compiled law, sampled law, exact PFL, open loop, noise, saturation, a
varying payload, a reference sampled per chunk), the same failures at the same step, and the
choice of loop named by ``meta["loop"]``."""

import math

import numpy as np
import pytest

from rsip.control import CollocatedPFL, robust_controller
from rsip.control.payload import SigmoidPayload
from rsip.errors import SimulationError
from rsip.models.cp import CurvatureModel
from rsip.mujoco import Chain, ExactPFL, Measurement
from rsip.mujoco import chain as chain_module
from rsip.mujoco.chain import ChainTrajectory
from rsip.params import PAPER
from rsip.references import step_reference

P = PAPER.replace(J_r=0.01)
REF = step_reference(t_step=0.2)


def _cp_pfl(**kw):
    return CollocatedPFL(CurvatureModel(P), reference=REF, kp=10.0, kd=math.sqrt(21.0), **kw)


def _case(name):
    """``(chain, simulate kwargs)`` of one mode, built fresh (a controller keeps state)."""
    chain = Chain(P.replace(tau_max=0.02) if name == "saturated" else P, 11 if name == "open loop" else 21)
    if name == "compiled law":
        return chain, {"controller": _cp_pfl()}
    if name == "sampled robust law":
        return chain, {"controller": robust_controller(CurvatureModel(P), reference=REF, kp=10.0, kd=math.sqrt(21.0),
                                                       control_period=2e-3), "control_period": 2e-3}
    if name == "ExactPFL":
        return chain, {"controller": ExactPFL(chain, reference=REF, kp=10.0, kd=math.sqrt(21.0))}
    if name == "reference and gains":
        return chain, {"reference": REF, "kp": 10.0, "kd": 4.0}
    if name == "open loop":
        return chain, {"qpos0": chain.qpos_from_reduced([0.3, 0.0, 0.0])}
    if name == "noise and hold":
        return chain, {"controller": _cp_pfl(), "control_period": 2e-3,
                       "measurement": Measurement(noise_q=1e-3, noise_qd=1e-2, seed=3)}
    if name == "saturated":
        return chain, {"controller": _cp_pfl()}
    if name == "varying payload":
        return chain, {"controller": _cp_pfl(), "payload": SigmoidPayload(m_obj=0.05, a=50.0, t_act=0.3)}
    raise AssertionError(name)


MODES = ("compiled law", "sampled robust law", "ExactPFL", "reference and gains", "open loop", "noise and hold",
         "saturated", "varying payload")


def _run(name, backend, t_final=0.8, **extra):
    chain, kw = _case(name)
    return chain.simulate(t_final=t_final, backend=backend, dt_out=0.01, **kw, **extra)


def _assert_identical(a, b):
    for f in ChainTrajectory._ARRAYS:  # every array a chain run records
        x, y = np.asarray(getattr(a, f)), np.asarray(getattr(b, f))
        assert x.shape == y.shape and np.array_equal(x, y), f"{f} differs: max |diff| {np.max(np.abs(x - y)):.3g}"


@pytest.mark.parametrize("name", MODES)
def test_native_loop_is_bit_identical_to_the_python_loop(name):
    py, nat = _run(name, "python"), _run(name, "native")
    assert py.meta["loop"] == "python" and nat.meta["loop"] == "native"
    _assert_identical(py, nat)
    assert py.meta.get("n_saturated") == nat.meta.get("n_saturated")
    if name == "saturated":
        assert nat.meta["n_saturated"] > 0
    if name != "open loop":
        assert np.ptp(nat.q[:, 0]) > 0.01  # the base moved: a run that did something


def test_auto_runs_the_native_loop_and_a_plain_callable_the_python_one():
    assert _run("compiled law", "auto", t_final=0.05).meta["loop"] == "native"
    chain = Chain(P, 6)
    traj = chain.simulate(t_final=0.02, controller=lambda t, q, qd: 0.0)
    assert traj.meta["loop"] == "python"
    with pytest.raises(ValueError, match="backend='native'"):
        chain.simulate(t_final=0.02, controller=lambda t, q, qd: 0.0, backend="native")


def test_chunks_and_a_reference_sampled_per_chunk_change_nothing(monkeypatch):
    """Progress returns to Python every few steps, and a long run samples the reference per
    chunk instead of from one table: the trajectory stays the Python loop's."""
    py = _run("reference and gains", "python")
    monkeypatch.setattr(chain_module, "_TABLE_STEPS", 10)
    monkeypatch.setattr(chain_module, "_NATIVE_CHUNK", 37)
    nat = _run("reference and gains", "native", progress=lambda done, total, what: None)
    _assert_identical(py, nat)


def test_a_torque_outside_the_validated_range_stops_both_loops_at_the_same_sample():
    errors = {}
    for backend in ("python", "native"):
        chain = Chain(P, 21)
        ctrl = CollocatedPFL(CurvatureModel(P), reference=step_reference(t_step=0.05, amplitude=3.0), kp=1e8,
                             kd=1e4)
        with pytest.raises(SimulationError, match="validated") as info:
            chain.simulate(t_final=0.5, controller=ctrl, backend=backend)
        errors[backend] = info.value
    a, b = errors["python"], errors["native"]
    assert a.t == b.t
    assert np.array_equal(a.x, b.x)
    _assert_identical(a.trajectory, b.trajectory)
