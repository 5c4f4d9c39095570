"""The shipped recipe (`jaxpole.rl.pair`): defined once, what the study and the CLI
use, and (slow) trained end to end."""

import os

import pytest

from jaxpole.rl import pair
from jaxpole.rl.config import TrainConfig


def test_the_recipe_is_defined_once_and_both_budgets_build():
    assert not os.path.isdir(os.path.join(os.path.dirname(pair.__file__), "..", "..",
                                          "train", "configs"))
    for budget in pair.BUDGETS:
        c = pair.pair_configs(budget)
        assert set(c) == {"swingup", "balance"}
        for task, cfg in c.items():
            assert isinstance(cfg, TrainConfig) and cfg.task == task
            assert cfg.iterations == pair.ITERATIONS[task][budget]
            assert 0 < cfg.actor_cooldown < 1
            assert cfg.env.handover is None  # train_pair adds it
    assert pair.pair_configs()["swingup"].env.obs_history == 4


def test_pair_does_not_import_the_cli():
    import ast

    tree = ast.parse(open(pair.__file__).read())
    names = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert "jaxpole.rl.cli" not in names


@pytest.mark.slow
def test_train_pair_trains_the_balancer_first_and_hands_over_to_it(tmp_path):
    import json

    small = {task: cfg.replace(num_envs=8, iterations=100, chunk_iterations=50,
                               warmup_steps=64, buffer_size=4096, batch_size=32,
                               updates_per_step=2)
             for task, cfg in pair.pair_configs("short").items()}
    info = pair.train_pair(0, str(tmp_path / "p"), configs=small, progress=False)
    with open(info["swingup"] + ".json") as f:
        meta = json.load(f)
    assert meta["config"]["env"]["handover"] == info["balance"]
    assert os.path.isfile(info["balance"] + ".npz")
    assert set(info["wall_s"]) == {"swingup", "balance"}


def test_time_to_95_is_training_time_without_scoring():
    # a hand-built train_pair info: the balancer 100 s (4 s of it scoring), the
    # swing-up's validation reaching 0.95 at its second chunk, 20 s of wall with 2 s
    # of scoring before it: 96 + 18 = 114 s
    info = {"curves": {
        "balance": {"wall_s": [50.0, 100.0], "validation_s": [0.0, 4.0]},
        "swingup": {"wall_s": [10.0, 20.0, 30.0], "validation_s": [0.0, 2.0, 4.0],
                    "validation_success": [0.5, 0.96, 0.99]}}}
    assert pair.time_to_95(info) == 114.0
    assert pair.time_to_95(info, target=0.999) is None
    del info["curves"]["balance"]["validation_s"]  # a balancer run without it
    assert pair.time_to_95(info) == 118.0


@pytest.mark.parametrize("bad", [["--validate", "-1"], ["--validate", "100001"],
                                 ["--n", "-3"]])
def test_pair_cli_refuses_bad_counts_before_training(tmp_path, capsys, bad):
    with pytest.raises(SystemExit) as err:
        pair.main(["0", str(tmp_path / "p"), *bad])
    assert err.value.code == 2
    assert "is invalid" in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "p")


def test_the_full_swingup_run_is_continued_to_its_second_cycle(tmp_path, monkeypatch):
    import jaxpole.rl.driver as driver

    calls = []

    def fake(config, seeds, out_dir, resume=False, **kw):
        calls.append((config.task, config.iterations, resume))
        os.makedirs(out_dir, exist_ok=True)
        with open(os.path.join(out_dir, "curves.csv"), "w") as f:
            f.write("seed,iteration,wall_s\n0,1,1.0\n")

    monkeypatch.setattr(driver, "run_training", fake)
    monkeypatch.setattr(driver, "check_seeds", lambda s: s)
    pair.train_pair(0, str(tmp_path / "full"), budget="full", handover=False,
                    progress=False)
    assert calls == [("balance", 5000, False), ("swingup", 18000, False),
                     ("swingup", 24000, True)]
    assert pair.CYCLES["swingup"]["full"] == (24000,)
    assert [pair.trained_iterations(t, b) for t in ("swingup", "balance")
            for b in ("full", "short")] == [24000, 6000, 5000, 5000]
    calls.clear()  # the short budget, and configs of others, run once
    pair.train_pair(0, str(tmp_path / "short"), budget="short", handover=False,
                    progress=False)
    pair.train_pair(0, str(tmp_path / "given"), budget="full", handover=False,
                    progress=False, configs=pair.pair_configs("full"))
    assert calls == [("balance", 5000, False), ("swingup", 6000, False),
                     ("balance", 5000, False), ("swingup", 18000, False)]


def test_the_short_budget_is_the_recipe_in_many_environments():
    short, full = pair.pair_configs("short"), pair.pair_configs("full")
    assert short["balance"] == full["balance"]  # one balancer for both budgets
    a, b = short["swingup"].to_dict(), full["swingup"].to_dict()
    assert {k for k in a if a[k] != b[k]} == {"iterations", "num_envs",
                                              "actor_cooldown"}
    assert short["swingup"].num_envs == 1024 and full["swingup"].num_envs == 32
