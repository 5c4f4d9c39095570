import os

import jax
import numpy as np
import pytest

from jaxpole.experiments import scenario
from jaxpole.experiments.study import StudyConfig, _push_plot, identify_real_pushes
from jaxpole.params import CartPoleParams


def test_week_two_changes_only_friction_by_the_documented_factors():
    w1, w2 = scenario.week1_plant(), scenario.week2_plant()
    for name, v1 in w1.asdict().items():
        v2 = w2.asdict()[name]
        if name == "coulomb_friction":
            assert v2 == pytest.approx(v1 * scenario.WEEK2_COULOMB_FACTOR)
        elif name == "viscous_friction":
            assert v2 == pytest.approx(v1 * scenario.WEEK2_VISCOUS_FACTOR)
        else:
            assert v2 == v1
    # the changed rig is one the RL agent could have met: inside Table 3's ranges
    assert 2.04 - 0.6 <= w2.coulomb_friction <= 2.04 + 0.6
    assert 4.26 - 1 <= w2.viscous_friction <= 4.26 + 1


def test_trials_start_hanging_within_the_papers_ranges():
    tr = scenario.trials(CartPoleParams(), 256, jax.random.key(0))
    s = np.asarray(tr.states0)
    assert s.shape == (256, 4) and tr.params.batch_shape == (256,)
    assert np.all(np.abs(s[:, 0]) <= 0.03) and np.all(np.abs(s[:, 1]) <= 0.2)
    np.testing.assert_allclose(s[:, 2], np.pi, rtol=1e-6)
    assert np.all(s[:, 3] == 0)
    assert s[:, 0].std() > 0.01  # really random


def test_study_config_validation():
    with pytest.raises(ValueError, match="trials"):
        StudyConfig(trials=3)
    with pytest.raises(ValueError, match="population"):
        StudyConfig(population=0)
    with pytest.raises(ValueError, match="f_max_sweep"):
        StudyConfig(f_max_sweep=(0.0,))
    with pytest.raises(ValueError, match="rl_budget"):
        StudyConfig(rl_budget="long")


def test_push_plot_models_are_eq10_with_the_fitted_parameters():
    # Fig. 6's curves come from the routes' parameters: check against Eq. (10) by hand
    from jaxpole import sysid

    plant = CartPoleParams()
    pushes = sysid.push_experiment(plant, (4.2, 5.4), jax.random.key(0))
    fr = sysid.identify_friction(pushes.as_pushes())
    d = _push_plot(pushes, fr, force=5.4)
    assert d["force"] == pytest.approx(5.4)
    total, fc, k = 1.18, 2.04, 4.26  # the curves must track x(t) of Eq. (10) closely
    tau = d["t"]
    x10 = (5.4 - fc) * (
        tau / k - total / k**2 + total / k**2 * np.exp(-k / total * tau)
    )
    x_meas = d["x"] - d["x"][0]
    for name in ("x_tf", "x_cf"):
        fitted = d[name] - d[name][0]
        assert np.max(np.abs(fitted - x_meas)) < 0.01 * np.ptp(x_meas) + 2e-3
        assert np.max(np.abs(fitted - x10)) < 0.05 * np.ptp(x10) + 5e-3


def test_real_pushes_identify_when_the_data_is_there(shared_data_dir):
    out = identify_real_pushes(shared_data_dir)
    assert out is not None and len(out["files"]) == 4
    total, fc, k = out["kp"]
    assert 0.2 < total < 2.0 and 0.0 < fc < 3.0 and 0.0 < k < 10.0


def test_real_pushes_absent_is_none(tmp_path):
    assert identify_real_pushes(str(tmp_path)) is None


@pytest.mark.slow
def test_tiny_study_writes_a_report(tmp_path):
    from jaxpole.experiments.report import write_report
    from jaxpole.experiments.study import run_study

    cfg = StudyConfig(trials=8, population=8, f_max_sweep=(3.0,), train=False)
    results = run_study(cfg, str(tmp_path), log=lambda s: None)
    path = write_report(results, str(tmp_path))
    text = open(path).read()
    for needle in ("Table 4", "Table 5", "Identification", "week 2, re-identified",
                   "paper noise + EKF"):
        assert needle in text
    filtered = scenario.FILTERED
    cells = [results["model_based"]["week1"], results["week2"]["reidentified"],
             results["rl"]["scores"]["week2"], *results["population"].values()]
    for cell in cells:
        assert set(cell) == {"lab", "paper_noise", filtered}
        assert cell[filtered]["n"] == 8
    for fig in (
        "fig6_push.png",
        "fig8_model_based.png",
        "fig9_barriers.png",
        "fig11_rl.png",
        "population.png",
        "results.json",
    ):
        assert os.path.getsize(tmp_path / fig) > 0


def test_report_names_every_departure_from_table2_and_nothing_else():
    from jaxpole.experiments.report import _departures
    from jaxpole.rl.pair import RECIPE

    text = _departures()
    swingup, balance = text.split(" | ")
    for part, task in ((swingup, "swingup"), (balance, "balance")):
        assert part.startswith(task + ":")
        for field in ("twin_critic", "layer_norm", "n_step", "policy_delay"):
            assert field in RECIPE[task] and f"{field} " in part
        assert "hidden" not in part  # the paper's (128, 200) networks are kept
    assert "env.obs_history 1 -> 4" in swingup
    assert "obs_history" not in balance
    assert "noise 'ou' -> 'gaussian'" in balance and "noise 'ou'" not in swingup
