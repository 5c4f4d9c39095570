import inspect
import os
import shutil

import jax
import numpy as np
import pytest

from jaxpole.experiments import scenario
from jaxpole.experiments.study import (
    StudyConfig,
    _push_plot,
    identify_real_pushes,
)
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
    with pytest.raises(ValueError, match="StudyConfig.recipe = 'full' must be one"):
        StudyConfig(recipe="full")
    with pytest.raises(ValueError, match="paper_ddpg = 'yes' must be True or False"):
        StudyConfig(paper_ddpg="yes")
    with pytest.raises(ValueError, match="train = 1 must be True or False"):
        StudyConfig(train=1)
    with pytest.raises(ValueError, match="raw_noise_plants = 3 must be an even int"):
        StudyConfig(raw_noise_plants=3)


def test_the_flags_set_the_papers_ddpg_and_the_recipe():
    from jaxpole.cli import build_parser
    from jaxpole.experiments.cli import _config

    def cfg(*argv):
        return _config(build_parser().parse_args(["study", *argv]))

    assert not cfg().paper_ddpg and cfg().recipe == "shipped"
    assert cfg("--paper-ddpg").paper_ddpg
    assert cfg("--budget", "paper").recipe == "paper"
    with pytest.raises(SystemExit):
        cfg("--budget", "full")  # deleted: not retrained with the recipe's changes
    # --no-train trains nothing, unless the paper's pair is asked for by name
    assert not cfg("--no-train").paper_ddpg and not cfg("--no-train").train
    no_train = cfg("--no-train", "--paper-ddpg")
    assert no_train.paper_ddpg and not no_train.train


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


def test_raw_noise_is_scored_on_the_head_of_the_trials_the_rest_on_all(monkeypatch):
    from jaxpole.controllers import model_based_from_params
    from jaxpole.experiments import scoring
    from jaxpole.params import sample_params, table3_ranges

    plants = sample_params(jax.random.key(1), table3_ranges(), n=6)
    trials = scenario.trials(CartPoleParams(), 6, jax.random.key(2)).replace(
        params=plants)
    ctrl = model_based_from_params(plants)  # one controller per plant
    seen = []  # lab, the raw paper noise, behind the filter: in this order

    def score(controller, cut, realism, *, batched, coarse):
        seen.append((controller, cut))
        return {"n": cut.states0.shape[0]}

    monkeypatch.setattr(scoring, "score", score)
    out = scoring.score_conditions(ctrl, trials, plants, own_model=True,
                                   batched=True, raw_noise_trials=2)
    assert out["lab"]["n"] == 6 and out[scenario.FILTERED]["n"] == 6
    assert out["paper_noise"]["n"] == 2
    _lab, (raw_ctrl, raw), _filtered = seen
    np.testing.assert_array_equal(raw.states0, trials.states0[:2])
    np.testing.assert_array_equal(raw.params.pole_com, plants.pole_com[:2])
    for cut, full in zip(jax.tree.leaves(raw_ctrl), jax.tree.leaves(ctrl),
                         strict=True):
        np.testing.assert_array_equal(cut, full[:2])  # plant i keeps controller i
    with pytest.raises(ValueError, match=r"n = 7 must be in \[1, 6\]"):
        scenario.head(trials, 7)


def test_the_report_says_when_the_raw_noise_cells_score_fewer_plants():
    from jaxpole.experiments.report import _raw_noise_sentence

    def population(raw):
        return {"rl_composite": {"lab": {"n": 1000}, "paper_noise": {"n": raw},
                                 scenario.FILTERED: {"n": 1000}}}

    assert "first 100 of the 1000 plants" in _raw_noise_sentence(population(100))
    assert _raw_noise_sentence(population(1000)) == ""


def test_real_pushes_absent_is_none(tmp_path):
    assert identify_real_pushes(str(tmp_path)) is None


@pytest.mark.slow
def test_tiny_study_writes_a_report(tmp_path):
    from jaxpole.experiments.report import write_report
    from jaxpole.experiments.study import run_study

    cfg = StudyConfig(trials=8, population=8, f_max_sweep=(3.0,), train=False,
                      map_size=2, map_trials=2)
    results = run_study(cfg, str(tmp_path), log=lambda s: None)
    path = write_report(results, str(tmp_path))
    text = open(path).read()
    for needle in ("Table 4", "Table 5", "Identification", "week 2, re-identified",
                   "paper noise + EKF", "integrated at 1 ms", "Robustness maps",
                   "of 8 |"):
        assert needle in text
    filtered = scenario.FILTERED
    columns = results["columns"]
    cells = [results["model_based"]["week1"], results["week2"]["reidentified"],
             results["rl"]["scores"]["week2"], *results["population"].values(),
             *(c[week] for c in columns.values() for week in
               ("week1", "old_parameters", "reidentified"))]
    for cell in cells:
        assert set(cell) == {"lab", "paper_noise", filtered}
        assert cell[filtered]["n"] == 8 and cell["lab"]["scoring_step"] == 0.001
    assert "coarse" in results["model_based"]["week1"]["lab"]
    maps = results["robustness"]["maps"]
    assert list(maps) == ["pole_com-coulomb_friction", "cart_mass-viscous_friction"]
    for by_controller in maps.values():
        assert {"model_based", "ddpg"} <= set(by_controller)
        for m in by_controller.values():
            assert np.shape(m["successes"]) == (2, 2) and m["trials"] == 2
    for fig in (
        "fig6_push.png",
        "fig8_model_based.png",
        "fig9_barriers.png",
        "fig11_rl.png",
        "population.png",
        "results.json",
        "robustness_pole_com-coulomb_friction.png",
        "robustness_cart_mass-viscous_friction.png",
    ):
        assert os.path.getsize(tmp_path / fig) > 0


def _fake_pair_training(monkeypatch, actors=None):
    """`train_pair` and `score_everywhere` replaced by recorders (no training: the
    "trained" actors are the file prefixes ``actors[task]``, default the shipped
    files); returns the lists of their calls."""
    from jaxpole.experiments import rl_stage, scoring
    from jaxpole.rl.policy import SHIPPED

    calls = {"train": [], "score": []}
    real = inspect.signature(rl_stage.train_pair)
    actors = actors or {t: os.path.join(SHIPPED, t) for t in rl_stage.TASKS}

    def train_pair(seed, out_dir, **kw):
        real.bind(seed, out_dir, **kw)  # called as the real one can be
        calls["train"].append(dict(seed=seed, out_dir=out_dir, **kw))
        return {**actors,
                "wall_s": {"swingup": 12.0, "balance": 3.0}, "total_s": 13.0,
                "curves": {t: {"env_steps": [1.0, 2.0], "mean_return": [-9.0, -8.0]}
                           for t in rl_stage.TASKS}}

    def score_everywhere(controller, cfg, key):
        calls["score"].append((controller, key))
        return {"n_calls": len(calls["score"])}

    monkeypatch.setattr(rl_stage, "train_pair", train_pair)
    monkeypatch.setattr(scoring, "score_everywhere", score_everywhere)
    monkeypatch.setattr(scoring, "trajectory", lambda *a, **k: {"t": np.zeros(1)})
    return calls


def test_study_trains_the_paper_pair_apart_and_scores_it_like_the_other(
        monkeypatch, tmp_path):
    import json

    from jaxpole.experiments import rl_stage
    from jaxpole.experiments.report import _jsonable
    from jaxpole.experiments.study import _rl_controllers

    calls = _fake_pair_training(monkeypatch)
    stale = tmp_path / "rl_paper" / "old.txt"
    stale.parent.mkdir()
    stale.write_text("from an earlier run")
    cfg = StudyConfig(trials=2, population=2, train=False, paper_ddpg=True, seed=7)
    out = rl_stage.run(cfg, str(tmp_path), jax.random.key(3), log=lambda s: None)

    (train,) = calls["train"]
    assert train["seed"] == 7 and train["out_dir"] == str(tmp_path / "rl_paper")
    assert train["recipe"] == "paper" and train["progress"] is True
    assert not stale.exists()  # a study run starts afresh
    # scored as the other pair: the same function, the same key (the same trials)
    (_, k_other), (ctrl, k_paper) = calls["score"]
    assert np.array_equal(jax.random.key_data(k_other), jax.random.key_data(k_paper))
    assert out["paper"]["scores"] == {"n_calls": 2}
    assert _rl_controllers(out) == {"rl_composite": out["controller"],
                                    "rl_paper_table2": ctrl}
    t = out["paper"]["training"]
    assert t["swingup"]["iterations"] == 2000 and t["balance"]["iterations"] == 1000
    assert t["swingup"]["env_steps"] == 2000 * 256
    assert t["swingup"]["episodes"] == 1024 and t["balance"]["episodes"] == 512
    assert t["swingup"]["wall_s"] == 12.0 and out["paper"]["total_wall_s"] >= 0
    # results.json holds it (the controllers are dropped by run_study)
    for name in ("controller", "shipped_controller", "paper_controller"):
        out.pop(name)
    saved = json.loads(json.dumps(_jsonable(out)))
    assert saved["paper"]["training"]["balance"]["iterations"] == 1000
    assert saved["paper"]["scores"] == {"n_calls": 2}

    # off: nothing of it is trained or kept
    calls["train"].clear()
    cfg = StudyConfig(trials=2, population=2, train=False)
    out = rl_stage.run(cfg, str(tmp_path), jax.random.key(3), log=lambda s: None)
    assert not calls["train"] and "paper" not in out
    assert list(_rl_controllers(out)) == ["rl_composite"]


def test_study_scores_the_shipped_pair_only_where_the_trained_pair_differs(
        monkeypatch, tmp_path):
    from jaxpole.experiments import rl_stage
    from jaxpole.experiments.study import _rl_controllers

    # the fake's "trained" actors are the shipped files: one pair, scored once
    calls = _fake_pair_training(monkeypatch)
    cfg = StudyConfig(trials=2, population=2, train=True, seed=0)
    out = rl_stage.run(cfg, str(tmp_path), jax.random.key(3), log=lambda s: None)
    (train,) = calls["train"]
    assert train["recipe"] == cfg.recipe and train["seed"] == 0
    same = out["same_as_shipped"]
    assert same["swingup"] and same["balance"]
    assert "train_pair(0" in same["shipped_command"]
    assert len(calls["score"]) == 1 and "shipped_scores" not in out
    assert list(_rl_controllers(out)) == ["rl_composite"]

    # one weight changed: the shipped pair is scored beside it on the same trials
    changed = _changed_copy(tmp_path / "changed", "swingup")
    calls = _fake_pair_training(monkeypatch, actors=changed)
    out = rl_stage.run(cfg, str(tmp_path), jax.random.key(3), log=lambda s: None)
    assert not out["same_as_shipped"]["swingup"] and out["same_as_shipped"]["balance"]
    (_, k_shipped), (_, k_trained) = calls["score"]
    assert np.array_equal(jax.random.key_data(k_shipped),
                          jax.random.key_data(k_trained))
    assert out["shipped_scores"] == {"n_calls": 1}
    assert list(_rl_controllers(out)) == ["rl_trained_now", "rl_shipped"]


def _changed_copy(folder, task):
    """The shipped actors copied into ``folder``, ``task``'s first weight moved by
    one ulp; returns ``{task: file prefix}``."""
    from jaxpole.experiments.rl_stage import TASKS
    from jaxpole.rl.policy import SHIPPED

    folder.mkdir(exist_ok=True)
    out = {}
    for t in TASKS:
        with np.load(os.path.join(SHIPPED, t + ".npz")) as f:
            arrays = {k: f[k] for k in f.files}
        if t == task:
            k = sorted(arrays)[0]
            arrays[k] = arrays[k].copy()
            arrays[k].flat[0] = np.nextafter(arrays[k].flat[0], np.inf)  # one ulp
        np.savez(folder / f"{t}.npz", **arrays)
        shutil.copy(os.path.join(SHIPPED, t + ".json"), folder / f"{t}.json")
        out[t] = str(folder / t)
    return out


def test_same_as_shipped_tells_one_changed_weight(tmp_path):
    from jaxpole.experiments.rl_stage import same_as_shipped

    same = same_as_shipped(_changed_copy(tmp_path, "balance"))
    assert same["swingup"] is True and same["balance"] is False


def _cell(rate, n=8):
    from jaxpole.evaluate import wilson_interval

    one = {"success_rate": rate, "n": n,
           "success_ci95": list(wilson_interval(round(rate * n), n))}
    return {name: one for name in (*scenario.sensing_conditions(), scenario.FILTERED)}


def test_report_shows_the_paper_pair_beside_the_trained_and_shipped():
    from jaxpole.experiments.report import PAPER_ROW, _rl_lines

    def training(wall, iterations):
        return {"wall_s": wall, "iterations": iterations, "num_envs": 256,
                "env_steps": iterations * 256, "episodes": iterations * 256 / 500}

    rl = {"trained": True,
          "training": {"swingup": training(20.0, 100), "balance": training(10.0, 100)},
          "scores": {"week1": _cell(0.5), "week2": _cell(0.25)},
          "shipped_scores": {"week1": _cell(1.0), "week2": _cell(1.0)},
          "paper": {"training": {"swingup": training(61.0, 2000),
                                 "balance": training(33.0, 1000)},
                    "total_wall_s": 94.0,
                    "scores": {"week1": _cell(0.0), "week2": _cell(0.125)}}}
    text = "\n".join(_rl_lines(rl, {"10": "a/fig10.png", "10_paper": "a/p.png"}))
    assert "| swingup, Table 2 as written | 2000 x 256 | 512,000 | 1,024 | 61 s |" \
        in text
    assert "| balance, Table 2 as written | 1000 x 256 | 256,000 | 512 | 33 s |" in text
    zero, one8 = "0.0 % [0.0, 32.4] of 8", "12.5 % [2.2, 47.1] of 8"
    assert (f"| {PAPER_ROW} | {zero} | {zero} | {zero} | {one8} | {one8} | {one8} |"
            in text)
    half, quarter = "50.0 % [21.5, 78.5] of 8", "25.0 % [7.1, 59.1] of 8"
    assert f"| trained in this run | {half} | {half} | {half} | {quarter} |" in text
    assert "| shipped pair" in text
    assert "bit for bit" not in text and "differs from the shipped" not in text
    rl["same_as_shipped"] = {"swingup": True, "balance": True,
                             "shipped_command": "jaxpole.rl.train_pair(0)"}
    fig = {"10": "a/fig10.png", "10_paper": "a/p.png"}
    text = "\n".join(_rl_lines(rl, fig))
    assert "is the shipped pair bit for bit" in text
    assert "| shipped pair (trained by `jaxpole.rl.train_pair(0)`) |" in text
    # equal bits: the shipped pair is not scored again, its row is this run's
    alone = {k: v for k, v in rl.items() if k != "shipped_scores"}
    text = "\n".join(_rl_lines(alone, fig))
    assert f"| trained in this run (the shipped pair) | {half} |" in text
    assert "| shipped pair" not in text and "its scores are the shipped" in text
    rl["same_as_shipped"]["balance"] = False
    text = "\n".join(_rl_lines(rl, fig))
    assert "This run's balance actor differs from the shipped one" in text
    rl["same_as_shipped"]["swingup"] = False
    text = "\n".join(_rl_lines(rl, fig))
    assert "This run's swingup and balance actors differ from the shipped ones" in text
    assert "1000 swing-up and 500 balancing episodes: 2000 and 1000 iterations x " \
        "256 environments, 1,024 and 512 episodes of 10 s" in text
    assert "no hand-over" in text and "![Fig. 10, Table 2 as written](p.png)" in text
    assert "\n- swingup: `" in text and "\n- balance: `" in text
    # without it: no row, no sentence
    del rl["paper"], rl["same_as_shipped"]
    text = "\n".join(_rl_lines(rl, {"10": "a/fig10.png"}))
    assert PAPER_ROW not in text and "Table 2 as written |" not in text


@pytest.mark.slow
def test_tiny_study_reports_the_paper_pair(monkeypatch, tmp_path):
    # the real study, the paper pair's training replaced by the shipped actors
    import json

    from jaxpole.experiments import rl_stage
    from jaxpole.experiments.report import PAPER_ROW, write_report
    from jaxpole.experiments.study import run_study
    from jaxpole.rl.policy import SHIPPED

    def train_pair(seed, out_dir, **kw):
        assert kw["recipe"] == "paper"  # Table 2 as written, its hand-over off
        return {**{t: os.path.join(SHIPPED, t) for t in rl_stage.TASKS},
                "wall_s": {t: 1.0 for t in rl_stage.TASKS},
                "curves": {t: {"env_steps": [1.0], "mean_return": [-1.0]}
                           for t in rl_stage.TASKS}}

    monkeypatch.setattr(rl_stage, "train_pair", train_pair)
    cfg = StudyConfig(trials=4, population=4, f_max_sweep=(3.0,), train=False,
                      paper_ddpg=True, mpc=False, map_size=2, map_trials=1)
    results = run_study(cfg, str(tmp_path), log=lambda s: None)
    text = open(write_report(results, str(tmp_path))).read()
    assert PAPER_ROW in text and "| rl_paper_table2 |" in text
    saved = json.load(open(tmp_path / "results.json"))
    assert saved["config"]["paper_ddpg"] is True
    assert saved["rl"]["paper"]["training"]["swingup"]["iterations"] == 2000
    # the same actors on the same trials score the same
    assert saved["rl"]["paper"]["scores"] == saved["rl"]["scores"]
    assert saved["population"]["rl_paper_table2"] == saved["population"]["rl_composite"]
    assert os.path.getsize(tmp_path / "fig10_paper_training.png") > 0


def test_rates_carry_their_wilson_interval_and_count():
    from jaxpole.evaluate import wilson_interval
    from jaxpole.experiments.report import _pct

    # 8 of 10: Wilson 95 % = (0.4902, 0.9433) by hand (centre 0.7163, half 0.2266)
    cell = {"success_rate": 0.8, "success_ci95": list(wilson_interval(8, 10)), "n": 10}
    assert _pct(cell) == "80.0 % [49.0, 94.3] of 10"
    coarse = {"step": 0.01, "successes": 7, "success_rate": 0.7}
    assert _pct({**cell, "coarse": coarse}) == ("80.0 % [49.0, 94.3] of 10 "
                                                "(10 ms: 70.0 %)")
    same = {**coarse, "successes": 8, "success_rate": 0.8}
    assert _pct({**cell, "coarse": same}) == "80.0 % [49.0, 94.3] of 10"
    edge = {"success_rate": 0.0, "success_ci95": list(wilson_interval(0, 10)), "n": 10}
    assert _pct(edge) == "0.0 % [0.0, 27.8] of 10"


def test_study_config_refuses_bad_map_settings():
    with pytest.raises(ValueError, match="map_size = 1 must be an int >= 2"):
        StudyConfig(map_size=1)
    with pytest.raises(ValueError, match="map_trials = 0 must be an int >= 1"):
        StudyConfig(map_trials=0)


def test_the_mpc_column_can_be_left_out():
    from jaxpole.experiments import study

    ident = {"kp": [1.18, 2.04, 4.26], "xi": [1.18, 0.0264, 0.007744]}
    assert list(study.model_controllers(ident, mpc=False)) == ["model_based"]
    maps = study.map_controllers(CartPoleParams(), study.model_based_from_params(
        CartPoleParams()), mpc=False)
    assert list(maps) == ["model_based", "ddpg"] and maps["ddpg"][1] is None


def test_the_mpc_column_plans_on_the_identified_model():
    from jaxpole.experiments import study

    ident = {"kp": [1.18, 2.04, 4.26], "xi": [1.18, 0.0264, 0.007744]}
    columns = study.model_controllers(ident)
    assert list(columns) == ["model_based", "mpc"]
    ctrl, model, own = columns["mpc"]
    # the paper's controller's filter trusts the identified model; the MPC's does not
    assert columns["model_based"][2] is True and own is False
    plant = study._identified_plant(ident)
    assert ctrl.period == pytest.approx(0.02)
    for name, value in plant.asdict().items():
        assert float(getattr(model, name)) == pytest.approx(float(value))


def _cells(rate):
    one = {"success_rate": rate, "success_ci95": [rate, rate], "n": 10}
    return {"lab": one, "paper_noise": one, scenario.FILTERED: one}


def test_table4_has_a_row_per_week_and_controller():
    from jaxpole.experiments.report import _table4

    results = {
        "model_based": {"week1": _cells(0.1)},
        "week2": {"old_parameters": _cells(0.2), "reidentified": _cells(0.3)},
        "columns": {"mpc": {"week1": _cells(0.4), "old_parameters": _cells(0.5),
                            "reidentified": _cells(0.6)}},
        "rl": {"scores": {"week1": _cells(0.7), "week2": _cells(0.8)}},
    }
    rows = _table4(results)[2:]
    assert len(rows) == 9
    expect = [("week 1", "model-based", 10), ("week 1", "MPC", 40),
              ("week 1", "DDPG", 70), ("week 2, old parameters", "model-based", 20),
              ("week 2, old parameters", "MPC", 50),
              ("week 2, old parameters", "DDPG", 80),
              ("week 2, re-identified", "model-based", 30),
              ("week 2, re-identified", "MPC", 60),
              ("week 2, re-identified", "DDPG", 80)]
    for row, (week, who, pct) in zip(rows, expect, strict=True):
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[0] == week and cells[1].startswith(who)
        assert cells[2] == f"{pct:.1f} % [{pct:.1f}, {pct:.1f}] of 10"
    del results["columns"]
    assert len(_table4(results)) == 2 + 6


def test_study_flags_set_the_mpc_column_and_the_maps():
    from jaxpole.cli import build_parser
    from jaxpole.experiments.cli import _config

    def cfg(*argv):
        return _config(build_parser().parse_args(["study", *argv]))

    default = cfg()
    assert default.mpc and (default.map_size, default.map_trials) == (6, 4)
    changed = cfg("--no-mpc", "--map-size", "3", "--map-trials", "2")
    assert not changed.mpc and (changed.map_size, changed.map_trials) == (3, 2)
    assert cfg("--mpc").mpc
    with pytest.raises(ValueError, match="map_size = 1"):
        cfg("--map-size", "1")
