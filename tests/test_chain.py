"""The MuJoCo chain (rsip.mujoco): generated files, frame, statics against the elastica, exact
PFL, energy balance, reduced view, rollouts, bad input."""

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pytest

from rsip import elastica as E
from rsip.errors import SimulationError
from rsip.models.cp import CurvatureModel
from rsip.mujoco import CHAIN_FILE, SCENE_FILE, Chain, ChainTrajectory, open_loop_rollout, write_models
from rsip.mujoco.chain import build_spec, link_lengths
from rsip.mujoco.files import model_texts
from rsip.params import PAPER, Params

MODELS = Path(__file__).resolve().parents[1] / "models"
MJ_RESIDUAL = 1e-12  # N m: MuJoCo's generalized force at a shooting root (exact recurrence)
PFL_EXACT = 1e-9  # relative: realised base acceleration against the commanded one


def _no_warnings(data) -> list[str]:
    return [mujoco.mjtWarning(i).name for i, w in enumerate(data.warning) if w.number > 0]


def _same_xml(a: str, b: str, rtol: float = 1e-9) -> bool:
    """The same MJCF up to number formatting (robust to MuJoCo's float printing)."""

    def same(x, y):
        if x.tag != y.tag or set(x.attrib) != set(y.attrib) or len(x) != len(y):
            return False
        for k, v in x.attrib.items():
            w = y.attrib[k]
            if v != w:
                try:
                    fa, fb = np.array(v.split(), float), np.array(w.split(), float)
                except ValueError:
                    return False
                if fa.shape != fb.shape or not np.allclose(fa, fb, rtol=rtol, atol=1e-12):
                    return False
        return all(same(c, d) for c, d in zip(x, y))

    return same(ET.fromstring(a), ET.fromstring(b))


# --- generated files -------------------------------------------------------------------------
def test_committed_models_match_a_fresh_generation():
    fresh = model_texts()
    for name in (CHAIN_FILE, SCENE_FILE):
        committed = (MODELS / name).read_text(encoding="utf-8")
        assert _same_xml(committed, fresh[name]), (
            f"models/{name} is stale: regenerate with "
            "python -c \"from rsip.mujoco import write_models; write_models('models')\""
        )


@pytest.mark.parametrize("name", [CHAIN_FILE, SCENE_FILE])
def test_committed_models_compile_and_step_one_second_without_warnings(name):
    model = mujoco.MjModel.from_xml_path(str(MODELS / name))
    data = mujoco.MjData(model)
    data.qpos[0] = 0.3  # leaning: the rod falls and swings
    while data.time < 1.0:
        mujoco.mj_step(model, data)
    assert not _no_warnings(data)
    assert np.all(np.isfinite(data.qpos))


@pytest.mark.parametrize("n_links", [2, 4, 10, 100])
def test_generated_chain_steps_one_second_without_warnings(n_links):
    params = PAPER.replace(n=min(PAPER.n, n_links - 1))  # the fit order a chain of n_links can take
    chain = Chain(params, n_links)
    chain.reset(q=[2.5, 0.5, 0.0][: params.nq])
    while chain.data.time < 1.0:
        mujoco.mj_step(chain.model, chain.data)
    assert not _no_warnings(chain.data)
    assert chain.model.nq == n_links and chain.model.nu == 1


def test_write_models_writes_compilable_files(tmp_path):
    paths = write_models(tmp_path, PAPER, 6)
    assert set(paths) == {CHAIN_FILE, SCENE_FILE}
    model = mujoco.MjModel.from_xml_path(str(paths[SCENE_FILE]))
    assert model.nq == 6
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object") >= 0
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "front") >= 0
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([CHAIN_FILE, SCENE_FILE])


def test_write_models_never_leaves_partial_files(tmp_path, monkeypatch):
    write_models(tmp_path, PAPER, 6)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    with pytest.raises(ValueError):
        write_models(tmp_path, PAPER, 1)  # bad input: nothing is touched
    with pytest.raises(ValueError, match="does not exist"):
        write_models(tmp_path / "missing", PAPER, 6)

    def boom(self, *a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(Path, "write_text", boom)
    with pytest.raises(OSError):
        write_models(tmp_path, PAPER, 8)
    monkeypatch.undo()
    after = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert after == before  # old files intact, no temporary files left


# --- model, frame, reduced view --------------------------------------------------------------
def test_masses_stiffness_and_names():
    chain = Chain(PAPER, 11)
    m = chain.model
    h = PAPER.L / 10
    assert chain.h == pytest.approx(h) and chain.rho == 1e-3  # regularized massless rod
    assert link_lengths(PAPER.L, 11).sum() == pytest.approx(PAPER.L)
    assert mujoco.mj_getTotalmass(m) == pytest.approx(PAPER.m + chain.rho * PAPER.L, rel=1e-12)
    assert np.allclose(m.jnt_stiffness[1:], PAPER.k * PAPER.L / h)
    assert np.allclose(m.dof_damping[1:], PAPER.beta * PAPER.L / h)
    assert m.jnt_stiffness[0] == PAPER.k_r and m.dof_damping[0] == PAPER.beta_r
    tip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "tip")
    assert m.body_inertia[tip, 2] == pytest.approx(PAPER.m * PAPER.D**2 / 12)
    for j in range(11):
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"joint_{j}") == j
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"link_{j}") >= 0
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, "motor") == 0
    chain.set_payload(0.3)
    assert mujoco.mj_getTotalmass(m) == pytest.approx(PAPER.m + 0.3 + chain.rho * PAPER.L, rel=1e-12)
    dense = Chain(PAPER.replace(rho=0.2), 11)
    assert dense.rho == 0.2
    assert mujoco.mj_getTotalmass(dense.model) == pytest.approx(PAPER.m + 0.2 * PAPER.L)


def test_frame_is_the_papers():
    chain = Chain(PAPER, 21)
    chain.reset()
    assert np.allclose(chain.tip_position(), [0.0, PAPER.L], atol=1e-15)  # upright
    chain.reset(qpos=np.r_[math.pi / 2, np.zeros(20)])
    assert np.allclose(chain.tip_position(), [-PAPER.L, 0.0], atol=1e-14)  # counter-clockwise
    assert np.allclose(chain.model.opt.gravity, [0.0, -PAPER.g, 0.0])
    rng = np.random.default_rng(3)
    qpos = rng.normal(size=21) * 0.4
    chain.reset(qpos=qpos)
    pts = chain.backbone()
    assert np.allclose(pts[-1], chain.tip_position(), atol=1e-14)
    assert np.allclose(pts[1:-1], chain.data.xpos[2:22, :2], atol=1e-14)  # bodies link_1 .. link_20


def test_reduced_view_is_exact_on_cp_shapes_and_matches_cp_kinematics():
    q = np.array([0.4, 2.0, -1.5])
    cp = CurvatureModel(PAPER)
    errs = []
    for n in (11, 21, 41):
        chain = Chain(PAPER, n)
        chain.reset(q=q, qd=[0.1, -0.2, 0.3])
        assert np.allclose(chain.reduced_coordinates(), q, atol=1e-13)
        assert np.allclose(chain.reduced_velocities(), [0.1, -0.2, 0.3], atol=1e-13)
        errs.append(np.linalg.norm(chain.tip_position() - cp.tip_position(q)))
    # the chain samples the CP shape: its tip is the trapezoidal rule of CP's, O(h^2)
    assert errs[0] / errs[1] == pytest.approx(4.0, rel=0.05)
    assert errs[1] / errs[2] == pytest.approx(4.0, rel=0.05)


# --- statics ---------------------------------------------------------------------------------
@pytest.mark.parametrize("theta_rd, count", [(0.0, 3), (0.5, 3), (-1.2, 3), (2.0, 1), (math.pi, 1)])
def test_static_equilibria_are_mujoco_equilibria(theta_rd, count):
    chain = Chain(PAPER, 21)
    eqs = chain.static_equilibria(theta_rd)
    assert len(eqs) == count
    for e in eqs:
        assert e.qpos[0] == pytest.approx(theta_rd, abs=1e-15)
        assert e.residual < MJ_RESIDUAL
        f = chain.generalized_forces(e.qpos)
        assert np.max(np.abs(f[1:])) < MJ_RESIDUAL
        assert e.base_torque == pytest.approx(-f[0])
        assert e.stable == (e.min_eigenvalue > 0)
    if count == 3:
        assert [e.stable for e in eqs] == [True, False, True]


def test_static_equilibria_with_payload_and_periodicity():
    chain = Chain(PAPER, 21)
    a = chain.static_equilibria(0.5, dm=0.3)
    b = chain.static_equilibria(0.5 + 2 * math.pi, dm=0.3)
    assert chain.payload == 0.0  # restored
    assert len(a) == len(b) == 3
    for x, y in zip(a, b):
        assert np.allclose(x.tip, y.tip, atol=1e-12)
        assert x.qpos[0] + 2 * math.pi == pytest.approx(y.qpos[0])
    # heavier tip: the hanging branch sags lower
    c = chain.static_equilibria(0.5)
    assert a[-1].tip[1] < c[-1].tip[1]


@pytest.mark.parametrize("theta_rd, rho", [(0.5, None), (2.0, None), (0.5, 0.3)])
def test_statics_converge_to_the_elastica_at_second_order(theta_rd, rho):
    params = PAPER if rho is None else PAPER.replace(rho=rho)
    errors = []
    for n in (11, 21, 41):
        chain = Chain(params, n)
        ref = E.elastica_equilibria(params, theta_rd, rho=chain.rho)
        eqs = chain.static_equilibria(theta_rd)
        assert len(eqs) == len(ref)
        assert [e.stable for e in eqs] == [r.stable for r in ref]
        errors.append(max(np.linalg.norm(e.tip - r.tip) for e, r in zip(eqs, ref)))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all((orders > 1.9) & (orders < 2.2)), orders
    assert errors[-1] < 1e-3


def test_chain_blue_sky_angle_converges_to_the_elastica():
    ref = E.blue_sky_angle(PAPER, rho=1e-3)
    errs = [abs(Chain(PAPER, n).blue_sky_angle() - ref) for n in (21, 41)]
    assert errs[1] < 6e-4 and errs[0] / errs[1] == pytest.approx(4.0, rel=0.1)
    chain = Chain(PAPER, 41)
    th = chain.blue_sky_angle()
    assert len(chain.static_equilibria(th - 1e-4)) == 3
    assert len(chain.static_equilibria(th + 1e-4)) == 1


# --- control ---------------------------------------------------------------------------------
@pytest.mark.parametrize("J_r", [0.0, 0.05])  # a hub inertia (armature) must keep it exact
@pytest.mark.parametrize("integrator", ["implicitfast", "euler", "discrete"])
def test_exact_pfl_realises_the_commanded_base_acceleration(integrator, J_r):
    chain = Chain(PAPER.replace(J_r=J_r), 15, integrator=integrator)
    chain.reset(q=[0.3, 1.0, -0.5], qd=[0.2, 0.5, 0.1])
    m, d = chain.model, chain.data
    for v in (0.0, 1.3, -4.0):
        mujoco.mj_step1(m, d)
        tau = chain.pfl_torque(v)
        assert tau == pytest.approx(chain.pfl_torque_dense(v), rel=1e-9, abs=1e-12)
        v0 = d.qvel[0]
        d.ctrl[0] = tau
        mujoco.mj_step2(m, d)
        assert (d.qvel[0] - v0) / m.opt.timestep == pytest.approx(v, rel=PFL_EXACT, abs=PFL_EXACT)


def test_exact_pfl_closed_loop_is_the_discrete_pd_loop():
    chain = Chain(PAPER, 21)

    def ref(t):
        return math.sin(t), math.cos(t), -math.sin(t)

    kp, kd = 4.0, 3.0
    traj = chain.simulate(t_final=3.0, reference=ref, kp=kp, kd=kd, dt_out=0.5)
    assert isinstance(traj, ChainTrajectory)
    h = chain.model.opt.timestep
    th = thd = 0.0
    out = []
    for k in range(3001):
        if k % 500 == 0:
            out.append(th)
        r = ref(k * h)
        thd += h * (r[2] + kd * (r[1] - thd) + kp * (r[0] - th))
        th += h * thd
    assert np.allclose(traj.q[:, 0], out, atol=1e-12)
    assert traj.meta["input"] == "exact PFL"


def test_array_references_are_sampled_once_with_the_same_result():
    chain = Chain(PAPER, 8)
    vec = chain.simulate(t_final=0.5, reference=lambda t: (np.sin(t), np.cos(t), -np.sin(t)), kp=4.0, kd=3.0)
    scal = chain.simulate(
        t_final=0.5, reference=lambda t: (math.sin(t), math.cos(t), -math.sin(t)), kp=4.0, kd=3.0
    )
    assert np.allclose(vec.qpos, scal.qpos, atol=1e-14, rtol=0)


def test_controller_hook_drives_the_chain_through_the_reduced_view():
    chain = Chain(PAPER, 11)
    calls = []

    class Ctrl:
        wants_payload = True

        def __call__(self, t, q, qd, *, dm):
            calls.append((q.shape, dm))
            return 0.5 * (1.0 - q[0]) - 0.1 * qd[0]  # gentle: the light rod barely loads the base

    traj = chain.simulate(t_final=0.5, controller=Ctrl(), payload=0.2, dt_out=0.05)
    assert calls[0] == ((3,), 0.2)
    assert np.allclose(traj.tau[:, 0], 0.5 * (1.0 - traj.q[:, 0]) - 0.1 * traj.qd[:, 0])
    assert np.allclose(traj.q, chain.reduced_coordinates(traj.qpos))


def test_payload_settles_on_the_static_equilibrium():
    """Hold theta_rd = 2 with the exact PFL, pick 0.3 kg (sigmoid, Section V-A): the chain swings
    about, then settles on, the static equilibrium computed for the payload (the swing is a
    gravity mode with little bending, hence lightly damped: compare its mean)."""
    chain = Chain(PAPER, 11)
    eq0 = chain.static_equilibria(2.0)[0]
    traj = chain.simulate(
        t_final=30.0,
        reference=lambda t: (2.0, 0.0, 0.0),
        kp=4.0,
        kd=4.0,
        qpos0=eq0.qpos,
        payload=lambda t: 0.3 / (1.0 + math.exp(-4.0 * (t - 2.0))),
        dt_out=0.05,
    )
    eq1 = chain.static_equilibria(2.0, dm=0.3)[0]
    assert traj.dm[-1] == pytest.approx(0.3)
    late = traj.t > 20.0
    assert np.linalg.norm(traj.tip[late].mean(axis=0) - eq1.tip) < 1e-4
    assert np.max(np.linalg.norm(traj.tip[late] - eq1.tip, axis=1)) < 2e-3
    assert np.linalg.norm(traj.tip[0] - eq0.tip) < 1e-12
    assert chain.payload == pytest.approx(0.3)


# --- energy ----------------------------------------------------------------------------------
def test_energy_balance_with_damping_accounted_is_first_order_in_the_step():
    errs = []
    for dt in (1e-3, 2.5e-4):
        chain = Chain(PAPER, 11, timestep=dt)
        traj = chain.simulate(t_final=2.0, q0=[0.5, 1.0, 0.0], dt_out=0.01)
        balance = traj.energy - traj.energy[0] + traj.dissipated - traj.work_in
        errs.append(np.max(np.abs(balance)))
        assert traj.dissipated[-1] > 1.0  # the balance is not trivially small
    assert errs[1] < 2e-3 * traj.dissipated[-1]
    assert errs[0] / errs[1] == pytest.approx(4.0, rel=0.15)


def test_energy_is_conserved_without_damping_to_first_order():
    params = PAPER.replace(beta=0.0, beta_r=0.0, rho=0.05)
    errs = []
    for dt in (1e-4, 1e-5):
        traj = Chain(params, 6, timestep=dt).simulate(t_final=0.2, q0=[0.5, 1.0, 0.0], dt_out=0.01)
        assert np.all(traj.dissipated == 0.0) and np.all(traj.work_in == 0.0)
        errs.append(np.max(np.abs(traj.energy - traj.energy[0])) / abs(traj.energy[0]))
    assert errs[1] < 3e-4
    assert errs[0] / errs[1] == pytest.approx(10.0, rel=0.2)


def test_energy_balance_with_the_controller_on():
    chain = Chain(PAPER, 11, timestep=2.5e-4)

    def ref(t):
        return math.sin(2 * t), 2 * math.cos(2 * t), -4 * math.sin(2 * t)

    traj = chain.simulate(t_final=2.0, reference=ref, kp=25.0, kd=10.0, dt_out=0.01)
    balance = traj.energy - traj.energy[0] + traj.dissipated - traj.work_in
    assert np.max(np.abs(balance)) < 1e-3 * np.max(np.abs(traj.work_in))


# --- batches and results ---------------------------------------------------------------------
def test_rollout_matches_simulate_and_threads_agree():
    chain = Chain(PAPER, 11)
    q0 = np.zeros((3, 11))
    q0[:, 0] = [0.3, -0.4, 2.0]
    states = chain.full_state(q0)
    one = open_loop_rollout(chain, states, nstep=400, nthread=1)
    two = open_loop_rollout(chain, states, nstep=400, nthread=2)
    assert one.qpos.shape == (3, 400, 11) and one.tip.shape == (3, 400, 2)
    assert np.array_equal(one.qpos, two.qpos)
    traj = chain.simulate(t_final=0.4, qpos0=q0[1], dt_out=chain.model.opt.timestep)
    assert np.allclose(traj.qpos[1:], one.qpos[1], atol=1e-14)
    assert np.allclose(traj.tip[1:], one.tip[1], atol=1e-14)
    assert one.steps_per_second > 0
    heavy = open_loop_rollout(chain, states, nstep=400, models=chain.payload_models([0.0, 0.3, 0.0]))
    assert np.array_equal(heavy.qpos[0], one.qpos[0]) and not np.allclose(heavy.qpos[1], one.qpos[1])


def test_trajectory_round_trip(tmp_path):
    chain = Chain(PAPER, 6)
    traj = chain.simulate(t_final=0.1, q0=[0.2, 0.0, 0.0], dt_out=0.02)
    traj.save(tmp_path / "t.npz")
    back = ChainTrajectory.load(tmp_path / "t.npz")
    assert np.array_equal(back.qpos, traj.qpos) and np.array_equal(back.q, traj.q)
    assert back.meta["n_links"] == 6 and len(back) == 6


def test_unstable_step_raises_with_the_partial_trajectory():
    # no damping at all: the stiff light links are unstable for implicitfast at a large step
    chain = Chain(PAPER.replace(beta=0.0, beta_r=0.0), 41, timestep=5e-3)
    with pytest.raises(SimulationError) as info:
        chain.simulate(t_final=5.0, q0=[0.5, 1.0, 0.0], dt_out=0.01)
    assert info.value.trajectory is not None and len(info.value.trajectory) >= 1


# --- bad input -------------------------------------------------------------------------------
@pytest.mark.parametrize("n_links", [1, 0, -3, 2.5, True, "10"])
def test_bad_number_of_links(n_links):
    with pytest.raises(ValueError, match="n_links"):
        Chain(PAPER, n_links)


def test_non_physical_parameters():
    for bad in ({"m": -1.0}, {"L": 0.0}, {"k": -1.0}, {"beta": float("nan")}, {"D": -0.1}):
        with pytest.raises(ValueError):
            Chain(Params(**bad), 10)
    with pytest.raises(ValueError, match="k > 0"):
        Chain(PAPER.replace(k=0.0), 10)
    with pytest.raises(ValueError, match="links need mass"):
        Chain(PAPER, 10, regularization=0.0)
    with pytest.raises(ValueError, match="timestep"):
        Chain(PAPER, 10, timestep=0.0)
    with pytest.raises(ValueError, match="integrator"):
        build_spec(PAPER, 10, integrator="rk4")
    with pytest.raises(ValueError, match="params"):
        Chain({"L": 1.0}, 10)


def test_bad_simulation_requests():
    chain = Chain(PAPER, 6)

    def ref(t):
        return 0.0, 0.0, 0.0

    with pytest.raises(ValueError, match="kp"):
        chain.simulate(t_final=0.1, reference=ref)
    with pytest.raises(ValueError, match="not both"):
        chain.simulate(t_final=0.1, reference=ref, kp=1, kd=1, controller=lambda t, q, qd: 0.0)
    with pytest.raises(ValueError, match="multiple of the timestep"):
        chain.simulate(t_final=0.1, dt_out=0.0015)
    with pytest.raises(ValueError, match="three numbers"):
        chain.simulate(t_final=0.1, reference=lambda t: 0.0, kp=1, kd=1)
    with pytest.raises(ValueError, match="shape"):
        chain.simulate(t_final=0.1, qpos0=np.zeros(3))
    with pytest.raises(ValueError, match="dm"):
        chain.set_payload(-0.1)
    with pytest.raises(ValueError, match="dm"):
        chain.static_equilibria(0.0, dm=-1.0)
    with pytest.raises(ValueError, match="nthread"):
        open_loop_rollout(chain, chain.full_state(np.zeros((1, 6))), nstep=3, nthread=0)
