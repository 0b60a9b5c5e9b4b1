"""Many chain runs at once (:func:`rsip.mujoco.simulate_batch`): each result is the single run's,
bit for bit, whatever the chains' parameters, the controllers' gains and periods and the number
of threads; a failed run is reported with its index and does not stop the others."""

import math

import numpy as np
import pytest

from rsip.control import CollocatedPFL, robust_controller
from rsip.errors import SimulationError
from rsip.models.cp import CurvatureModel
from rsip.mujoco import Chain, ChainTrajectory, simulate_batch
from rsip.params import PAPER
from rsip.references import step_reference

REF = step_reference(t_step=0.1)
VARIANTS = [PAPER.replace(J_r=0.01), PAPER.replace(J_r=0.02, k=1.1), PAPER.replace(J_r=0.005, m=0.9, beta=0.12),
            PAPER.replace(J_r=0.01, dm=0.01)]


def _controller(i):
    cp = CurvatureModel(PAPER.replace(J_r=0.01))
    if i % 2:
        return robust_controller(cp, reference=REF, kp=10.0 + i, kd=math.sqrt(21.0), control_period=2e-3)
    return CollocatedPFL(cp, reference=REF, kp=10.0 + i, kd=4.0)


def _options(i, chain):
    opts = {"qpos0": chain.qpos_from_reduced([0.0, -0.3 * (i + 1), 0.0])}
    if i % 2:
        opts["control_period"] = 2e-3
    return opts


def _same(a: ChainTrajectory, b: ChainTrajectory):
    for f in ChainTrajectory._ARRAYS:
        assert np.array_equal(getattr(a, f), getattr(b, f)), f


@pytest.mark.parametrize("workers", [1, 2])
def test_every_result_is_its_single_run(workers):
    chains = [Chain(p, 11) for p in VARIANTS]
    single = [c.simulate(t_final=0.5, controller=_controller(i), **_options(i, c)) for i, c in enumerate(chains)]
    chains = [Chain(p, 11) for p in VARIANTS]
    batch = simulate_batch(chains, t_final=0.5, controllers=[_controller(i) for i in range(len(chains))],
                           options=[_options(i, c) for i, c in enumerate(chains)], workers=workers)
    for i, (a, b) in enumerate(zip(single, batch, strict=True)):
        _same(a, b)
        assert b.meta["batch_index"] == i and b.meta["loop"] == "native"
    # the variants really differ (a batch of one run repeated would pass the loop above)
    assert len({float(b.qpos[-1, 0]) for b in batch}) == len(batch)


def test_a_failed_run_is_named_and_the_others_finish():
    chains = [Chain(PAPER, 6) for _ in range(3)]
    wild = CollocatedPFL(CurvatureModel(PAPER), reference=step_reference(amplitude=3.0, t_step=0.05), kp=1e8, kd=1e4)
    ctrls = [CollocatedPFL(CurvatureModel(PAPER), reference=REF, kp=10.0, kd=4.0), wild, None]
    res = simulate_batch(chains, t_final=0.3, controllers=ctrls, errors="return")
    assert isinstance(res[0], ChainTrajectory) and isinstance(res[2], ChainTrajectory)
    assert isinstance(res[1], SimulationError) and res[1].trajectory is not None
    chains = [Chain(PAPER, 6) for _ in range(3)]
    ctrls[1] = CollocatedPFL(CurvatureModel(PAPER), reference=step_reference(amplitude=3.0, t_step=0.05), kp=1e8,
                             kd=1e4)
    ctrls[0] = CollocatedPFL(CurvatureModel(PAPER), reference=REF, kp=10.0, kd=4.0)
    with pytest.raises(SimulationError) as info:
        simulate_batch(chains, t_final=0.3, controllers=ctrls)
    assert "run 1 of the batch of 3" in " ".join(getattr(info.value, "__notes__", []))


def test_progress_counts_the_runs():
    seen = []
    simulate_batch([Chain(PAPER, 6) for _ in range(3)], t_final=0.05, progress=lambda d, t, w: seen.append((d, t)))
    assert seen == [(1.0, 3.0), (2.0, 3.0), (3.0, 3.0)]


def test_bad_batches_are_refused_by_name():
    c = Chain(PAPER, 6)
    with pytest.raises(ValueError, match="more than once"):
        simulate_batch([c, c], t_final=0.1)
    ctrl = CollocatedPFL(CurvatureModel(PAPER), reference=REF, kp=10.0, kd=4.0)
    with pytest.raises(ValueError, match="controllers holds one controller object more than once"):
        simulate_batch([Chain(PAPER, 6), Chain(PAPER, 6)], t_final=0.1, controllers=[ctrl, ctrl])
    with pytest.raises(ValueError, match="one n_links"):
        simulate_batch([Chain(PAPER, 6), Chain(PAPER, 7)], t_final=0.1)
    with pytest.raises(ValueError, match="one per chain"):
        simulate_batch([Chain(PAPER, 6)], t_final=0.1, options=[{}, {}])
    with pytest.raises(ValueError, match="workers"):
        simulate_batch([Chain(PAPER, 6)], t_final=0.1, workers=2)
    with pytest.raises(ValueError, match="'controller' is an argument of simulate_batch"):
        simulate_batch([Chain(PAPER, 6)], t_final=0.1, controller=ctrl)
