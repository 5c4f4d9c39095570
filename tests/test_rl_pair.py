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
