import jax
import numpy as np
import pytest

from jaxpole.controllers import model_based_from_params
from jaxpole.evaluate import evaluate, summarize, wilson_interval
from jaxpole.experiments import scenario, scoring
from jaxpole.params import nominal


def test_scoring_step_is_one_millisecond_of_the_ten_millisecond_sample():
    assert scoring.SCORING_STEP == 0.001 and scoring.DT == pytest.approx(0.01)
    assert scoring.scoring_substeps() == 10
    assert scoring.scoring_substeps(0.0001) == 100
    assert scoring.scoring_substeps(scoring.DT) == 1
    for bad in (0.003, 0.0, -0.001, 0.02):
        with pytest.raises(ValueError, match="whole number"):
            scoring.scoring_substeps(bad)


@pytest.fixture(scope="module")
def scored():
    ctrl = model_based_from_params(nominal())
    trials = scenario.trials(scenario.week1_plant(), 4, jax.random.key(5))
    lab = scenario.sensing_conditions()["lab"]
    return ctrl, trials, lab, scoring.score(ctrl, trials, lab, coarse=True)


def _direct(ctrl, trials, lab, substeps):
    return summarize(evaluate(ctrl, trials.params, trials.key, states0=trials.states0,
                              duration=20.0, dt=0.01, substeps=substeps,
                              realism=lab, shard=4 % jax.local_device_count() == 0))


def test_score_integrates_the_plant_at_the_scoring_step(scored):
    ctrl, trials, lab, out = scored
    fine = _direct(ctrl, trials, lab, 10)  # 1 ms: ten RK4 sub-steps of 10 ms
    assert out["scoring_step"] == 0.001
    assert out["success_rate"] == fine["success_rate"]
    assert out["failure_counts"] == fine["failure_counts"]
    assert out["max_abs_x"] == pytest.approx(fine["max_abs_x"], rel=1e-5)
    assert out["success_ci95"] == list(
        wilson_interval(fine["failure_counts"]["success"], 4))


def test_score_coarse_is_the_same_trials_at_ten_milliseconds(scored):
    ctrl, trials, lab, out = scored
    coarse = _direct(ctrl, trials, lab, 1)
    c = out["coarse"]
    assert c["step"] == pytest.approx(0.01) and c["n"] == 4
    assert c["successes"] == coarse["failure_counts"]["success"]
    assert c["success_rate"] == coarse["success_rate"]
    assert c["failure_counts"] == coarse["failure_counts"]
    # and the two steps integrate differently (the 10 ms plant is not the 1 ms one)
    assert out["max_abs_x"]["max"] != coarse["max_abs_x"]["max"]


def test_trajectory_is_integrated_at_the_scoring_step():
    from jaxpole.simulate import simulate

    ctrl = model_based_from_params(nominal())
    plant, key = scenario.week1_plant(), jax.random.key(1)
    traj = scoring.trajectory(ctrl, plant, None, key, duration=2.0)
    ref = simulate(plant, ctrl, np.array([0.0, 0.0, np.pi, 0.0]), key, n_steps=200,
                   dt=0.01, substeps=10)
    np.testing.assert_allclose(traj["states"], np.asarray(ref.states), rtol=1e-5,
                               atol=1e-6)
    np.testing.assert_allclose(traj["t"][-1], 2.0)
