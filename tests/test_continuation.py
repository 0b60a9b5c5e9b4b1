"""The generic continuation core (rsip.analysis.continuation) on problems with closed-form answers,
and the R-SIP problems' Jacobians (rsip.analysis.problems) against finite differences."""

import math

import numpy as np
import pytest

from rsip import CurvatureModel
from rsip.analysis import continuation as C
from rsip.analysis.problems import TorqueProblem, ZeroDynamicsProblem, make_problem, potential_hessian
from rsip.errors import NumericalError

EXACT = 1e-12  # closed-form solutions, after Newton
FD = 1e-6  # central differences of step 1e-6, relative to the Jacobian's size


class Toy:
    """``F(x, lam)`` from a callable ``f(x, lam) -> (F (n,), dF/dx (n, n), dF/dlam (n,))``, batched
    by a loop; counts evaluations."""

    def __init__(self, f, n, *, period=None):
        self.f, self.n, self.period, self.residual_scale = f, n, period, 1.0
        self.evaluations = 0

    def eval(self, y, *, jac=True):
        y = np.asarray(y, dtype=float)
        flat = y.reshape(-1, self.n + 1)
        self.evaluations += 1
        F = np.empty((len(flat), self.n))
        J = np.empty((len(flat), self.n, self.n + 1))
        for i, yi in enumerate(flat):
            F[i], J[i, :, :-1], J[i, :, -1] = self.f(yi[:-1], yi[-1])
        F, J = F.reshape(y.shape[:-1] + (self.n,)), J.reshape(y.shape[:-1] + (self.n, self.n + 1))
        return (F, J, J[..., :-1].copy()) if jac else F

    def in_range(self, y):
        return np.ones(np.shape(y)[:-1], dtype=bool)


def circle():
    # x^2 + lam^2 = 1: a closed branch with folds in lam at (x, lam) = (0, +-1)
    return Toy(lambda x, lam: (np.array([x[0] ** 2 + lam**2 - 1.0]), np.array([[2 * x[0]]]),
                               np.array([2 * lam])), 1)


def test_trace_branch_closes_the_circle_and_finds_both_folds():
    prob = circle()
    box = (np.array([-5.0]), np.array([5.0]))
    Y, T, A, closed, ends = C.trace_branch(prob, np.array([1.0, 0.0]), (-2.0, 2.0), box, h_max=0.1)
    assert closed and ends == ("closed", "closed")
    np.testing.assert_allclose(np.hypot(Y[:, 0], Y[:, 1]), 1.0, atol=1e-10)
    np.testing.assert_allclose(np.linalg.norm(T, axis=1), 1.0, atol=1e-14)
    folds = C.branch_folds(prob, Y, T)
    got = sorted(f.solution.y[-1] for f in folds)
    np.testing.assert_allclose(got, [-1.0, 1.0], atol=EXACT)
    for f in folds:
        assert abs(f.solution.y[0]) < 1e-7 and abs(f.solution.det) < 1e-7
        assert abs(f.y_branch[-1]) == pytest.approx(1.0, abs=1e-10)  # Brent along the branch agrees
    Y2, _T2, _A2, is_fold = C.insert_folds(Y, T, A, folds)
    assert len(Y2) == len(Y) + 2 and is_fold.sum() == 2
    np.testing.assert_array_equal(np.abs(Y2[is_fold, -1]).round(9), [1.0, 1.0])


def test_window_ends_exactly_on_its_edges():
    # x - lam^3 = 0 has no fold; the branch leaves the window [-1, 0.5] exactly there
    prob = Toy(lambda x, lam: (np.array([x[0] - lam**3]), np.array([[1.0]]), np.array([-3 * lam**2])), 1)
    box = (np.array([-10.0]), np.array([10.0]))
    Y, _T, _A, closed, ends = C.trace_branch(prob, np.array([0.0, 0.0]), (-1.0, 0.5), box)
    assert not closed and ends == ("window", "window")
    assert Y[0, -1] == pytest.approx(-1.0, abs=EXACT) and Y[-1, -1] == pytest.approx(0.5, abs=EXACT)
    assert C.branch_folds(prob, Y, _T) == []


def test_a_periodic_branch_closes_modulo_its_period():
    # sin(x) = lam with x an angle: one closed curve on the cylinder, folds at lam = +-1
    prob = Toy(lambda x, lam: (np.array([math.sin(x[0]) - lam]), np.array([[math.cos(x[0])]]),
                               np.array([-1.0])), 1, period=2 * math.pi)
    box = (np.array([-1e6]), np.array([1e6]))
    traces, used = C.trace_all(prob, np.array([[0.0, 0.0], [math.pi, 0.0], [2 * math.pi, 0.0]]),
                               (-2.0, 2.0), box, h_max=0.2)
    assert used == 1 and len(traces) == 1  # the other seeds lie on the same curve (mod 2 pi)
    tr = traces[0]
    assert tr.closed
    assert abs(tr.Y[-1, 0] - tr.Y[0, 0]) == pytest.approx(2 * math.pi, abs=1e-9)
    np.testing.assert_allclose(sorted(f.solution.y[-1] for f in tr.folds), [-1.0, 1.0], atol=EXACT)
    # the two "distinct" rows 0 and 2 pi are one point modulo the period
    np.testing.assert_array_equal(C.dedupe(np.array([[0.0, 0.5], [2 * math.pi, 0.5], [1.0, 0.5]]),
                                           period=2 * math.pi), [0, 2])


def test_newton_fixed_trust_region_takes_unit_steps():
    # x = lam: from 0 towards lam = 5 with |step| <= 1 Newton walks 1, 2, 3, ...
    prob = Toy(lambda x, lam: (np.array([x[0] - lam]), np.array([[1.0]]), np.array([-1.0])), 1)
    Y, conv, _ = C.newton_fixed(prob, np.array([[0.0, 5.0]]), maxit=3, max_step=1.0)
    assert not conv[0] and Y[0, 0] == 3.0
    Y, conv, _ = C.newton_fixed(prob, np.array([[0.0, 5.0]]), maxit=7, max_step=1.0)
    assert conv[0] and Y[0, 0] == 5.0
    Y, conv, _ = C.newton_fixed(prob, np.array([[0.0, 5.0]]), maxit=2)
    assert conv[0] and Y[0, 0] == 5.0  # no trust region: one step, then a zero step


def test_follow_stops_before_the_fold_and_reports_it():
    # x^2 = lam followed from (1, 1) downwards: the branch x = sqrt(lam) ends at the fold lam = 0
    prob = Toy(lambda x, lam: (np.array([x[0] ** 2 - lam]), np.array([[2 * x[0]]]), np.array([-1.0])), 1)
    lams = np.linspace(1.0, -0.5, 31)
    done, Y, stopped = C.follow(prob, np.array([1.0, 1.0]), lams, accept=lambda y: y[0] > 0.3)
    assert stopped
    np.testing.assert_allclose(Y[:, 0], np.sqrt(done), atol=EXACT)
    assert done[-1] == pytest.approx(0.1) and len(done) == 19  # the last lam with sqrt(lam) > 0.3
    done, Y, stopped = C.follow(prob, np.array([1.0, 1.0]), lams[:10])
    assert not stopped and len(done) == 10


def test_fold_newton_refuses_a_problem_without_a_fold():
    prob = Toy(lambda x, lam: (np.array([x[0] - lam]), np.array([[1.0]]), np.array([-1.0])), 1)
    with pytest.raises(NumericalError, match="solve_fold"):
        C.fold_newton(prob, np.array([0.3, 0.3]))


@pytest.mark.parametrize("cls", [ZeroDynamicsProblem, TorqueProblem])
def test_problem_jacobian_is_the_derivative_of_its_residual(cls):
    """J = dF/dy by central differences, and its x block is the problem's eq. 32 block."""
    cp = CurvatureModel()
    prob = cls(cp, 0.3)
    rng = np.random.default_rng(7)
    for _ in range(3):
        y = rng.uniform(-1.5, 1.5, prob.n + 1)
        _F, J, H = prob.eval(y)
        h = 1e-6
        Jfd = np.stack([(prob.eval(y + h * e, jac=False) - prob.eval(y - h * e, jac=False)) / (2 * h)
                        for e in np.eye(prob.n + 1)], axis=-1)
        np.testing.assert_allclose(J, Jfd, atol=FD * np.abs(J).max())
        np.testing.assert_array_equal(J[:, :prob.n], prob.block(H) if cls is TorqueProblem else H[1:, 1:])
        np.testing.assert_array_equal(H, potential_hessian(cp, prob.q_of(y), dm=0.3))
        np.testing.assert_array_equal(H, H.T)


def test_the_two_problems_are_the_same_set():
    """Rows 2..nq of eq. (31) are the zero-dynamics equations; the torque is the holding torque."""
    cp = CurvatureModel()
    zd, tq = make_problem(cp, "zero_dynamics", 0.0), make_problem(cp, "torque", 0.0)
    q = np.array([0.7, -0.4, 1.1])
    yz = zd.y_of(q, q[0])
    tau = zd.holding_torque(yz)
    yt = tq.y_of(q, tau)
    np.testing.assert_array_equal(zd.q_of(yz), q)
    np.testing.assert_array_equal(tq.q_of(yt), q)
    Fz, Ft = zd.eval(yz, jac=False), tq.eval(yt, jac=False)
    np.testing.assert_array_equal(Ft[1:], Fz)
    assert abs(Ft[0]) < 1e-14
    with pytest.raises(ValueError, match="problem must be one of"):
        make_problem(cp, "bogus", 0.0)


def test_problems_refuse_heavy_loads_unless_told():
    cp = CurvatureModel()
    with pytest.raises(ValueError, match="load ratio"):
        ZeroDynamicsProblem(cp, 50.0)
    assert ZeroDynamicsProblem(cp, 50.0, load_check=False).dm == 50.0
    with pytest.raises(ValueError, match="dm"):
        ZeroDynamicsProblem(cp, -1.0, load_check=False)
