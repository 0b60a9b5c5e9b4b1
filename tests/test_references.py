"""References theta_rd(t) (paper Section V) and the pick-and-place payload sigmoid (Section V-A)."""

import math

import numpy as np
import pytest

from rsip.control import SigmoidPayload
from rsip.references import (
    arctan_reference,
    constant_reference,
    ramp_reference,
    sine_reference,
    step_reference,
)

FD_H = 1e-5  # s, central-difference step
FD_TOL = 1e-7  # absolute, on derivatives of O(1)


def _fd_check(ref, ts):
    """The returned first and second derivatives match central differences of the value."""
    for t in ts:
        _th, thd, thdd = ref(t)
        p, m = ref(t + FD_H), ref(t - FD_H)
        assert thd == pytest.approx((p[0] - m[0]) / (2 * FD_H), abs=FD_TOL)
        assert thdd == pytest.approx((p[1] - m[1]) / (2 * FD_H), abs=FD_TOL)


def test_paper_defaults():
    s, a = step_reference(), arctan_reference()
    assert (s.amplitude, s.t_step, s.smooth) == (math.pi / 2, 15.0, 0.0)
    assert a.t_shift == 15.0
    assert a(15.0) == (0.0, 1.0, 0.0)
    assert a(60.0)[0] == pytest.approx(math.atan(45.0), abs=1e-15)
    assert s(14.999) == (0.0, 0.0, 0.0) and s(15.0) == (math.pi / 2, 0.0, 0.0)
    assert s.breakpoints == (15.0,)


@pytest.mark.parametrize("ref, ts", [
    (arctan_reference(), [0.0, 14.2, 15.0, 15.7, 40.0]),
    (arctan_reference(amplitude=0.7, rate=2.5, offset=0.1, t_shift=3.0), [2.0, 3.1, 9.0]),
    (sine_reference(), [1.0, 10.0, 23.0]),
    (sine_reference(amplitude=1.0, frequency=0.3, phase=0.4, t_start=2.0), [2.5, 4.0]),
    (step_reference(1.0, 5.0, smooth=2.0), [4.1, 4.6, 5.0, 5.3, 5.9]),
    (ramp_reference(1.7, -2.2, t_start=40.0, rate=0.1), [41.0, 60.0]),
])
def test_derivatives_by_finite_differences(ref, ts):
    _fd_check(ref, ts)


def test_smoothed_step_is_c2_and_centred():
    ref = step_reference(2.0, 10.0, initial=-0.5, smooth=4.0)
    assert ref.breakpoints == (8.0, 12.0)
    assert ref(10.0)[0] == pytest.approx(0.5, abs=1e-15)  # midpoint at t_step
    for t_edge, val in ((8.0, -0.5), (12.0, 1.5)):
        for t in (t_edge - 1e-9, t_edge + 1e-9):
            th, thd, thdd = ref(t)
            assert th == pytest.approx(val, abs=1e-12)
            assert abs(thd) < 1e-9 and abs(thdd) < 1e-6  # C2 junctions
    th = ref(np.linspace(7.0, 13.0, 601))[0]
    assert np.all(np.diff(th) >= 0.0)


def test_ramp_phases():
    ref = ramp_reference(1.7, -2.2, t_start=40.0, rate=0.1)
    assert ref.direction == -1.0
    assert ref.t_end == pytest.approx(79.0)
    assert ref.breakpoints == (40.0, pytest.approx(79.0))
    assert ref(0.0) == (1.7, 0.0, 0.0)
    assert ref(50.0) == (pytest.approx(0.7), -0.1, 0.0)
    assert ref(100.0) == (pytest.approx(-2.2), 0.0, 0.0)
    assert ref.time_at(-2.0) == pytest.approx(77.0)
    with pytest.raises(ValueError, match="not on the ramp"):
        ref.time_at(2.0)


def test_array_input_keeps_shape():
    t = np.linspace(0.0, 30.0, 7).reshape(7, 1)
    for ref in (arctan_reference(), step_reference(), sine_reference(), constant_reference(0.3),
                ramp_reference(0.0, 1.0, t_start=1.0)):
        out = ref(t)
        assert all(np.shape(o) == (7, 1) for o in out)
        assert ref.sample(t.ravel()).shape == (7, 3)
        np.testing.assert_allclose(np.ravel(out[0]), [ref(float(ti))[0] for ti in t.ravel()])


@pytest.mark.parametrize("make, match", [
    (lambda: arctan_reference(rate=0.0), "arctan_reference.rate"),
    (lambda: arctan_reference(t_shift=float("nan")), "arctan_reference.t_shift"),
    (lambda: step_reference(smooth=-1.0), "step_reference.smooth"),
    (lambda: step_reference(amplitude="pi"), "step_reference.amplitude"),
    (lambda: sine_reference(frequency=-0.1), "sine_reference.frequency"),
    (lambda: ramp_reference(0.0, 1.0, t_start=0.0, rate=0.0), "ramp_reference.rate"),
    (lambda: constant_reference(math.inf), "constant_reference.value"),
    (lambda: step_reference()(float("nan")), "finite"),
])
def test_bad_arguments_are_named(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_payload_sigmoid():
    dm = SigmoidPayload(m_obj=0.3, a=4.0, t_act=40.0)
    assert dm(40.0) == pytest.approx(0.15)
    assert dm(0.0) < 1e-60 and dm(60.0) == pytest.approx(0.3, abs=1e-30)
    t = np.linspace(35.0, 45.0, 11)
    np.testing.assert_allclose(dm(t), 0.3 / (1.0 + np.exp(-4.0 * (t - 40.0))), rtol=1e-14)
    assert np.all(np.diff(dm(t)) > 0.0)
    with pytest.raises(ValueError, match="a"):
        SigmoidPayload(m_obj=0.3, a=0.0, t_act=40.0)
