"""rsip.control.Hardware: delays against the exact recurrence of the linearised sampled loop and
against the applied torque sequence, CP against the MuJoCo chain through the same delay, encoder
quantization, the slew-rate limit, and the argument checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm, solve_discrete_are

from rsip import CurvatureModel, Params, simulate
from rsip.control import Hardware, robust_controller
from rsip.control.hardware import MAX_DELAY_SAMPLES
from rsip.mujoco import Chain, ExactPFL
from rsip.references import step_reference

# The linearised loop. Its residual against the nonlinear CP run is the linearisation error: at the
# straight upright rest the dynamics are odd in x, so the first neglected terms are cubic and the
# relative residual grows as the amplitude squared (measured 5.7e-6 .. 7.1e-6 at 1e-3, 100 times
# that at 1e-2; the integrator's rtol 1e-10 lies far below). LIN_REL bounds it at amplitude 1e-3
# with a margin of ~14; a delay one sample off moves the response by 0.1 .. 0.9 relative.
LIN_REL = 1e-4
LIN_AMPLITUDES = (1e-3, 1e-2)
# CP against the 21-link chain: measured max |q_CP - q_chain| = 3.8e-3 rad (the robust law) and
# 5.7e-4 rad (the PD law) without delay, at most 17 % more with it (the reduction to CP's affine
# curvature), while the delays change each response by 2.7e-2 .. 5.6e-2 rad. The delayed
# difference may be AGREE_FACTOR times the undelayed one plus AGREE_FLOOR [rad].
AGREE_FACTOR = 3.0
AGREE_FLOOR = 1e-4
STATE_EXACT = 1e-14  # the state a law sees against the recorded one [rad, rad/s] (the same numbers)

LIN_PLANT = Params(J_r=0.01)  # a hub inertia: the fastest mode ~-480 1/s (without: ~-1e5, stiff)
X0_DIR = np.array([0.4, 1.0, -0.6, 0.0, 0.5, 0.0])


class _Linear:
    """``tau = -K [q, qd]``, recording what it sees ``(t, q, qd)`` and returns."""

    def __init__(self, K):
        self.K = np.asarray(K, dtype=float)
        self.seen: list = []
        self.out: list = []

    def reset(self):
        self.seen, self.out = [], []

    def __call__(self, t, q, qd):
        tau = -float(self.K @ np.concatenate([q, qd]))
        self.seen.append((t, np.array(q), np.array(qd)))
        self.out.append(tau)
        return tau


class _Varying(_Linear):
    """A law whose torque changes at every sample (a shift by one sample is visible)."""

    def __init__(self, nq):
        super().__init__(np.zeros(2 * nq))
        self.K[0], self.K[nq] = 2.0, 0.5

    def __call__(self, t, q, qd):
        super().__call__(t, q, qd)
        self.out[-1] += 0.2 * math.sin(9.0 * t) + 0.02
        return self.out[-1]


# --- (a) delays: the exact recurrence of the linearised zero-order-hold loop -------------------------
@pytest.fixture(scope="module")
def linear_loop():
    """CP linearised at the straight upright rest, ``M dx = [[0, I], [-(K + dG/dq), -D]] x + e tau``
    (``C`` vanishes at rest), its zero-order hold over ``T`` by the matrix exponential of the
    augmented system ``[[A, B], [0, 0]]``, and a discrete LQR gain that makes the delayed loops decay."""
    cp = CurvatureModel(LIN_PLANT)
    dyn = cp.regularized  # what simulate integrates
    nq, T = cp.nq, 0.01
    z = np.zeros(nq)
    M = dyn.mass_matrix(z)
    A = np.block([[np.zeros((nq, nq)), np.eye(nq)],
                  [-np.linalg.solve(M, dyn.potential_hessian(z)), -np.linalg.solve(M, dyn.damping_matrix())]])
    B = np.concatenate([np.zeros(nq), np.linalg.solve(M, dyn.input_matrix(z)[:, 0])])
    n = 2 * nq
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n], aug[:n, n] = A * T, B * T
    E = expm(aug)
    Ad, Bd = E[:n, :n], E[:n, n]
    R = 10.0
    P = solve_discrete_are(Ad, Bd[:, None], np.eye(n), np.array([[R]]))
    K = (Bd @ P @ Ad) / (R + Bd @ P @ Bd)
    return cp, T, Ad, Bd, K


def _recurrence(Ad, Bd, K, x0, n, *, actuator_delay, sensor_delay):
    """``x_{k+1} = Ad x_k + Bd u_k``, ``u_k = c_{k - d_a}`` (zero for ``k < d_a``), ``c_k = -K
    x_{max(k - d_s, 0)}`` (before ``d_s`` samples the first one): ``x_0 .. x_n``, ``u_0 .. u_{n-1}``."""
    xs, cs, us = [np.asarray(x0, dtype=float)], [], []
    for k in range(n):
        cs.append(-K @ xs[max(k - sensor_delay, 0)])
        us.append(cs[k - actuator_delay] if k >= actuator_delay else 0.0)
        xs.append(Ad @ xs[-1] + Bd * us[-1])
    return np.array(xs), np.array(us)


@pytest.mark.parametrize("actuator_delay, sensor_delay", [(0, 0), (3, 0), (0, 3), (2, 1)])
def test_delays_follow_the_exact_recurrence_of_the_linearised_sampled_loop(linear_loop, actuator_delay,
                                                                           sensor_delay):
    cp, T, Ad, Bd, K = linear_loop
    t_final = 1.5
    n = round(t_final / T)
    err = {}
    for amp in LIN_AMPLITUDES:
        x0 = amp * X0_DIR
        hw = Hardware(_Linear(K), control_period=T, actuator_delay=actuator_delay, sensor_delay=sensor_delay)
        traj = simulate(cp, t_final=t_final, x0=x0, controller=hw, dt_out=T, rtol=1e-10, atol=1e-14)
        xs, us = _recurrence(Ad, Bd, K, x0, n, actuator_delay=actuator_delay, sensor_delay=sensor_delay)
        assert traj.x.shape == xs.shape
        scale = np.max(np.abs(xs))
        err[amp] = max(np.max(np.abs(traj.x - xs)), np.max(np.abs(traj.tau[:n, 0] - us)) * scale
                       / np.max(np.abs(us))) / scale
    small, large = LIN_AMPLITUDES
    assert err[small] < LIN_REL, err
    # the residual is the linearisation's: it scales as the amplitude squared (an offset of the
    # hardware would not shrink with the amplitude)
    assert err[large] / err[small] == pytest.approx((large / small) ** 2, rel=0.25), err
    # a delay one sample off is far outside the tolerance: the test sees one sample
    xs, _ = _recurrence(Ad, Bd, K, X0_DIR, n, actuator_delay=actuator_delay, sensor_delay=sensor_delay)
    for da, ds in ((actuator_delay + 1, sensor_delay), (actuator_delay, sensor_delay + 1)):
        other, _ = _recurrence(Ad, Bd, K, X0_DIR, n, actuator_delay=da, sensor_delay=ds)
        assert np.max(np.abs(other - xs)) > 100 * LIN_REL * np.max(np.abs(xs))


@pytest.mark.parametrize("plant_kind", ["CP", "chain"])
@pytest.mark.parametrize("actuator_delay, sensor_delay", [(4, 0), (0, 3), (2, 2)])
def test_applied_torque_is_the_computed_one_shifted_and_the_law_sees_the_old_state(plant_kind, actuator_delay,
                                                                                   sensor_delay):
    """The route without linearisation: the torque applied at sample ``k`` is the one the law
    computed at ``k - d_a`` (zero before), exactly; the law at ``k`` saw the measured state of
    ``k - d_s`` (the first one before)."""
    plant = CurvatureModel(LIN_PLANT) if plant_kind == "CP" else Chain(LIN_PLANT, n_links=11)
    T = 5e-3  # five chain steps
    law = _Varying(3)
    hw = Hardware(law, control_period=T, actuator_delay=actuator_delay, sensor_delay=sensor_delay)
    traj = simulate(plant, t_final=0.4, x0=np.array([0.1, 0.3, -0.2, 0.0, 0.0, 0.0]), controller=hw, dt_out=T)
    assert hw.n_calls == len(law.out) and hw.delay == actuator_delay + sensor_delay
    n = len(law.out)  # CP: the samples t_k < t_final; the chain samples t_final too
    assert n == len(traj.t) - (plant_kind == "CP")
    computed = np.array(law.out)
    assert np.all(np.diff(computed) != 0.0)
    shifted = np.concatenate([np.zeros(actuator_delay), computed[: n - actuator_delay]])
    assert np.array_equal(traj.tau[:n, 0], shifted)
    assert np.allclose([s[0] for s in law.seen], T * np.arange(n), rtol=0.0, atol=1e-12)
    for k, (_, q, qd) in enumerate(law.seen):
        j = max(k - sensor_delay, 0)
        np.testing.assert_allclose(q, traj.q[j], rtol=0.0, atol=STATE_EXACT)
        np.testing.assert_allclose(qd, traj.qd[j], rtol=0.0, atol=STATE_EXACT)


def test_the_reference_backend_applies_the_same_delays():
    """scipy's integrators around the NumPy terms (the oracle backend), a few samples."""
    cp = CurvatureModel(LIN_PLANT)
    law = _Varying(3)
    hw = Hardware(law, control_period=0.02, actuator_delay=2, sensor_delay=1)
    traj = simulate(cp, t_final=0.2, x0=np.array([0.1, 0.3, -0.2, 0.0, 0.0, 0.0]), controller=hw, dt_out=0.02,
                    backend="reference")
    assert traj.meta["backend"] == "reference"
    computed = np.array(law.out)
    n = len(computed)
    assert n == 10
    np.testing.assert_array_equal(traj.tau[:n, 0], np.concatenate([[0.0, 0.0], computed[: n - 2]]))
    for k, (_, q, qd) in enumerate(law.seen):
        np.testing.assert_allclose(q, traj.q[max(k - 1, 0)], rtol=0.0, atol=STATE_EXACT)
        np.testing.assert_allclose(qd, traj.qd[max(k - 1, 0)], rtol=0.0, atol=STATE_EXACT)


def test_no_effects_is_the_controller_itself_and_each_run_starts_empty():
    cp = CurvatureModel(LIN_PLANT)
    x0 = np.array([0.1, 0.3, -0.2, 0.0, 0.0, 0.0])
    plain = simulate(cp, t_final=0.3, x0=x0, controller=_Varying(3), control_period=0.01, dt_out=0.01)
    hw = Hardware(_Varying(3), control_period=0.01)
    assert np.array_equal(simulate(cp, t_final=0.3, x0=x0, controller=hw, dt_out=0.01).x, plain.x)
    delayed = Hardware(_Varying(3), control_period=0.01, actuator_delay=3, sensor_delay=2, slew_rate=5.0)
    a = simulate(cp, t_final=0.3, x0=x0, controller=delayed, dt_out=0.01)
    b = simulate(cp, t_final=0.3, x0=x0, controller=delayed, dt_out=0.01)  # reset: nothing of run a left
    assert np.array_equal(a.x, b.x) and np.array_equal(a.tau, b.tau)
    assert np.max(np.abs(a.x - plain.x)) > 1e-3


# --- (b) CP and the chain through the same delay --------------------------------------------------
AGREE_PLANT = Params(k=5.0, J_r=0.01)  # a hub inertia: the CP-designed law is stable on the chain


class _PD:
    """A model-free base PD law on the step reference."""

    def __init__(self, ref):
        self.ref = ref

    def __call__(self, t, q, qd):
        return 2.0 * (self.ref(t)[0] - q[0]) - 0.5 * qd[0]


@pytest.fixture(scope="module")
def agree_runs():
    cp, chain = CurvatureModel(AGREE_PLANT), Chain(AGREE_PLANT, n_links=21)
    ref, T = step_reference(0.5, 0.1), 5e-3
    laws = {"robust": lambda: robust_controller(cp, reference=ref, kp=10.0, kd=math.sqrt(21.0),
                                                control_period=T),
            "pd": lambda: _PD(ref)}
    cache = {}

    def run(law, actuator_delay, sensor_delay):
        key = (law, actuator_delay, sensor_delay)
        if key not in cache:
            cache[key] = tuple(
                simulate(plant, t_final=1.0, controller=Hardware(laws[law](), control_period=T,
                                                                 actuator_delay=actuator_delay,
                                                                 sensor_delay=sensor_delay), dt_out=0.01).q
                for plant in (cp, chain))
        return cache[key]

    return run


@pytest.mark.parametrize("law, actuator_delay, sensor_delay",
                         [("robust", 0, 2), ("robust", 1, 1), ("pd", 4, 0)])
def test_cp_and_the_chain_agree_through_the_same_delay_as_without_it(agree_runs, law, actuator_delay,
                                                                     sensor_delay):
    q_cp0, q_chain0 = agree_runs(law, 0, 0)
    q_cp, q_chain = agree_runs(law, actuator_delay, sensor_delay)
    undelayed = np.max(np.abs(q_cp0 - q_chain0))
    delayed = np.max(np.abs(q_cp - q_chain))
    bound = AGREE_FACTOR * undelayed + AGREE_FLOOR
    assert delayed <= bound, (delayed, undelayed)
    # the delay changes the response by much more than that: a delay on one plant only (or another
    # delay on each) would break the agreement
    effect = min(np.max(np.abs(q_cp - q_cp0)), np.max(np.abs(q_chain - q_chain0)))
    assert effect > bound + undelayed, (effect, bound)


# --- (c) quantization, slew rate --------------------------------------------------------------------
@pytest.mark.parametrize("plant_kind, counts", [("CP", 1024), ("chain", (1024, 512, None))])
def test_the_law_sees_the_nearest_encoder_count_and_exact_velocities(plant_kind, counts):
    plant = CurvatureModel(LIN_PLANT) if plant_kind == "CP" else Chain(LIN_PLANT, n_links=11)
    T = 5e-3
    law = _Varying(3)
    hw = Hardware(law, control_period=T, counts_per_rev=counts)
    traj = simulate(plant, t_final=0.4, x0=np.array([0.1, 0.3, -0.2, 0.0, 0.0, 0.0]), controller=hw, dt_out=T)
    counts = (counts, None, None) if isinstance(counts, int) else counts
    q_seen = np.array([s[1] for s in law.seen])
    qd_seen = np.array([s[2] for s in law.seen])
    n = len(q_seen)
    q_true, qd_true = traj.q[:n], traj.qd[:n]
    np.testing.assert_allclose(qd_seen, qd_true, rtol=0.0, atol=STATE_EXACT)
    for i, c in enumerate(counts):
        if c is None:
            np.testing.assert_allclose(q_seen[:, i], q_true[:, i], rtol=0.0, atol=STATE_EXACT)
            continue
        step = 2.0 * math.pi / c
        levels = q_seen[:, i] / step
        np.testing.assert_allclose(levels, np.round(levels), rtol=0.0, atol=1e-9)  # multiples of 2 pi / c
        assert np.max(np.abs(q_seen[:, i] - q_true[:, i])) <= 0.5 * step * (1.0 + 1e-9)  # the nearest one
        np.testing.assert_allclose(q_seen[:, i], np.round(q_true[:, i] / step) * step, rtol=0.0, atol=1e-12)
        assert len(np.unique(np.round(levels))) >= 5  # the run crosses several counts


def test_quantize_rounds_to_the_nearest_count():
    hw = Hardware(lambda t, q, qd: 0.0, control_period=1e-3, counts_per_rev=8)
    step = math.pi / 4
    np.testing.assert_allclose(hw.quantize([0.5, 0.3, -0.3]), [step, 0.3, -0.3], rtol=0.0, atol=1e-15)
    np.testing.assert_allclose(hw.quantize([-0.3 * step, 0.0]), [0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(hw.quantize([2.6 * step, 1.0]), [3 * step, 1.0], rtol=1e-15)
    both = Hardware(lambda t, q, qd: 0.0, control_period=1e-3, counts_per_rev=(8, 4, None))
    np.testing.assert_allclose(both.quantize([0.5, 1.0, 0.7]), [step, math.pi / 2, 0.7], rtol=1e-15)


@pytest.mark.parametrize("actuator_delay", [0, 2])
def test_slew_rate_bounds_every_step_and_is_the_clipped_command(linear_loop, actuator_delay):
    """``a_k = clip(c_k, a_{k-1} - s T, a_{k-1} + s T)``, ``a_{-1} = 0``, then the actuator delay:
    exactly, with the band binding on the first samples (a large first command ramps up) and on
    every sample ``|a_k - a_{k-1}| <= s T``."""
    cp, T, _, _, K = linear_loop
    s = 10.0
    law = _Linear(K)
    hw = Hardware(law, control_period=T, slew_rate=s, actuator_delay=actuator_delay)
    traj = simulate(cp, t_final=1.0, x0=0.05 * X0_DIR, controller=hw, dt_out=T)
    commanded = np.array(law.out)
    n = len(commanded)
    slewed, last = np.empty(n), 0.0
    for k, c in enumerate(commanded):
        last = slewed[k] = min(max(c, last - s * T), last + s * T)
    applied = traj.tau[:n, 0]
    delayed = np.concatenate([np.zeros(actuator_delay), slewed[: n - actuator_delay]])
    np.testing.assert_array_equal(applied, delayed)
    steps = np.abs(np.diff(np.concatenate([[0.0], applied])))
    assert np.max(steps) <= s * T * (1.0 + 1e-12)
    assert np.count_nonzero(np.isclose(steps, s * T, rtol=1e-12, atol=0.0)) >= 10  # the limit acts ...
    assert np.count_nonzero(slewed == commanded) >= 50  # ... and lets a slow enough command through
    assert hw.commanded == commanded[-1] and hw.output == applied[-1]


# --- arguments ------------------------------------------------------------------------------------
def _law(t, q, qd):
    return 0.0


@pytest.mark.parametrize("kwargs, name", [
    (dict(actuator_delay=1.5e-3), "actuator_delay"),  # not a whole number of 1 ms periods
    (dict(sensor_delay=2.5e-3), "sensor_delay"),
    (dict(actuator_delay=-1), "actuator_delay"),
    (dict(sensor_delay=-1e-3), "sensor_delay"),
    (dict(actuator_delay=MAX_DELAY_SAMPLES + 1), "actuator_delay"),
    (dict(sensor_delay=1e3), "sensor_delay"),  # 10^6 periods
    (dict(actuator_delay=True), "actuator_delay"),
    (dict(actuator_delay="2"), "actuator_delay"),
    (dict(sensor_delay=math.nan), "sensor_delay"),
    (dict(counts_per_rev=-4096), "counts_per_rev"),
    (dict(counts_per_rev=0), "counts_per_rev"),
    (dict(counts_per_rev=4096.0), "counts_per_rev"),
    (dict(counts_per_rev=True), "counts_per_rev"),
    (dict(counts_per_rev="4096"), "counts_per_rev"),
    (dict(counts_per_rev=()), "counts_per_rev"),
    (dict(counts_per_rev=(4096, -1)), r"counts_per_rev\[1\]"),
    (dict(slew_rate=0.0), "slew_rate"),
    (dict(slew_rate=-1.0), "slew_rate"),
    (dict(slew_rate=math.inf), "slew_rate"),
    (dict(control_period=0.0), "control_period"),
    (dict(control_period=-1e-3), "control_period"),
    (dict(control_period=math.nan), "control_period"),
])
def test_invalid_arguments_name_the_argument(kwargs, name):
    kw = {"control_period": 1e-3, **kwargs}
    with pytest.raises(ValueError, match=name):
        Hardware(_law, **kw)


def test_delays_in_seconds_and_other_refusals():
    hw = Hardware(_law, control_period=1e-3, actuator_delay=3e-3, sensor_delay=np.int64(2))
    assert (hw.actuator_delay, hw.sensor_delay, hw.delay) == (3, 2, 5)
    assert Hardware(_law, control_period=0.01, actuator_delay=0.07).actuator_delay == 7
    with pytest.raises(ValueError, match="control_period is required"):
        Hardware(_law)
    with pytest.raises(ValueError, match="controller"):
        Hardware(None, control_period=1e-3)
    cp = CurvatureModel(LIN_PLANT)
    robust = robust_controller(cp, reference=0.0, kp=10.0, kd=4.0, control_period=1e-3)
    assert Hardware(robust).control_period == 1e-3
    with pytest.raises(ValueError, match=r"0\.002.*0\.001"):
        Hardware(robust, control_period=2e-3)
    chain = Chain(LIN_PLANT, n_links=6)
    with pytest.raises(ValueError, match="full MuJoCo state"):
        Hardware(ExactPFL(chain, reference=step_reference(), kp=1.0, kd=1.0), control_period=1e-3)
    odd = Hardware(_law, control_period=1e-3, counts_per_rev=(1024, None))
    with pytest.raises(ValueError, match="counts_per_rev has 2 entries"):
        odd(0.0, np.zeros(3), np.zeros(3))


def test_calls_off_the_sample_grid_are_refused():
    hw = Hardware(_law, control_period=1e-3)
    hw(0.0, np.zeros(3), np.zeros(3))
    assert hw(0.0, np.ones(3), np.ones(3)) == 0.0 and hw.n_calls == 1  # the same sample: the held output
    with pytest.raises(ValueError, match="control_period"):
        hw(1.5e-3, np.zeros(3), np.zeros(3))
    hw(1e-3, np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="time went back"):
        hw(0.5e-3, np.zeros(3), np.zeros(3))
    hw.reset()
    hw(0.5e-3, np.zeros(3), np.zeros(3))  # a new run may start anywhere
    assert hw.n_calls == 1


def test_samples_far_from_t0_zero_are_on_the_grid():
    """``t_k = t0 + k T`` rounds to ``eps |t|``: at ``t0 = 10^7 s`` that is ~1e-9 s, more than a
    1e-6 T tolerance at T = 0.1 ms; every sample of the grid is accepted."""
    hw = Hardware(_law, control_period=1e-4)
    for t in 1e7 + 1e-4 * np.arange(2000):
        hw(t, np.zeros(3), np.zeros(3))
    assert hw.n_calls == 2000


def test_a_batch_of_states_is_refused():
    hw = Hardware(_law, control_period=1e-3)
    with pytest.raises(ValueError, match="one state"):
        hw(0.0, np.zeros((2, 3)), np.zeros((2, 3)))


def test_wrapping_keeps_what_the_controllers_last_run_left():
    cp = CurvatureModel(LIN_PLANT)
    robust = robust_controller(cp, reference=step_reference(0.3, 0.0), kp=10.0, kd=4.0, control_period=1e-2)
    simulate(cp, t_final=0.1, controller=robust, dt_out=0.01, backend="reference")
    seen = (robust.n_calls, robust.disturbance)
    assert seen[0] == 10 and seen[1] != 0.0
    wrapped = Hardware(robust)  # what the last run left stays readable
    assert (robust.n_calls, robust.disturbance) == seen
    simulate(cp, t_final=0.05, controller=wrapped, dt_out=0.01)  # the run resets it
    assert robust.n_calls == wrapped.n_calls == 5
