"""The shipped recipe (`jaxpole.rl.pair`): defined once, what the study and the CLI
use, and (slow) trained end to end."""

import os

import pytest

from jaxpole.plant import LAB_NOISE_STD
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


def _small_pair():
    """The recipe's pair at toy sizes; the swing-up episodes start near the top so
    the balancer acts in them."""
    small = {task: cfg.replace(num_envs=8, iterations=100, chunk_iterations=50,
                               warmup_steps=64, buffer_size=4096, batch_size=32,
                               updates_per_step=2)
             for task, cfg in pair.pair_configs("short").items()}
    small["swingup"] = small["swingup"].replace(
        env=dict(start=dict(theta=[-0.1, 0.1])))
    return small


def _weights(prefix):
    import numpy as np

    with np.load(prefix + ".npz") as z:
        return {k: z[k] for k in z.files}


def _same(a, b):
    import numpy as np

    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_train_pair_hands_over_to_the_balancer_side_by_side_or_after_it(tmp_path):
    import json

    from jaxpole.rl.driver import run_training

    small = _small_pair()
    after = pair.train_pair(0, str(tmp_path / "after"), configs=small, lag=None,
                            progress=False)
    with open(after["swingup"] + ".json") as f:
        assert json.load(f)["config"]["env"]["handover"] == after["balance"]
    assert after["lag"] == small["balance"].num_chunks
    assert set(after["wall_s"]) == {"swingup", "balance"}
    # lag None: the bits of training the two one after the other, the swing-up
    # agent behind the exported balancer
    seq = tmp_path / "seq"
    run_training(small["balance"], [0], str(seq / "balance"), progress=False)
    prefix = str(seq / "balance" / "policy_seed0" / "balance")
    run_training(small["swingup"].replace(env=dict(handover=prefix)), [0],
                 str(seq / "swingup"), progress=False)
    assert _same(_weights(after["balance"]), _weights(prefix))
    assert _same(_weights(after["swingup"]),
                 _weights(str(seq / "swingup" / "policy_seed0" / "swingup")))
    # side by side (lag 1: the swing-up's first chunk behind the balancer after
    # its first): the same seed gives the same bits, whichever thread ends first;
    # the balancer of the moment changed what the swing-up agent learned
    side = [pair.train_pair(0, str(tmp_path / f"side{i}"), configs=small, lag=1,
                            progress=False) for i in range(2)]
    assert _same(_weights(side[0]["swingup"]), _weights(side[1]["swingup"]))
    assert _same(_weights(side[0]["balance"]), _weights(after["balance"]))
    assert not _same(_weights(side[0]["swingup"]), _weights(after["swingup"]))
    with pytest.raises(ValueError, match="lag = -1 is invalid"):
        pair.train_pair(0, str(tmp_path / "bad"), configs=small, lag=-1)


def test_run_side_by_side_steps_each_run_behind_its_lag():
    from types import SimpleNamespace

    from jaxpole.rl.driver import run_side_by_side

    log = []

    class Fake:
        def __init__(self, name, chunks):
            self.name, self.chunks, self.next = name, chunks, 0

        @property
        def done(self):
            return self.next >= self.chunks

        def step(self):
            log.append((self.name, self.next))
            self.next += 1

    runs = [Fake("b", 3), Fake("s", 2)]
    seen = []
    run_side_by_side(runs, lags=[0, 2], before_step=lambda t: seen.append(
        (t, runs[0].next, runs[1].next)))
    assert seen == [(0, 0, 0), (1, 1, 0), (2, 2, 0), (3, 3, 1)]
    assert sorted(log) == [("b", 0), ("b", 1), ("b", 2), ("s", 0), ("s", 1)]
    for bad in ([0], [0, -1], [0, 1.5]):
        with pytest.raises(ValueError, match="lags = .* is invalid"):
            run_side_by_side([SimpleNamespace(done=True)] * 2, lags=bad)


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
    # side by side: the swing-up run started after the balancer's first chunk
    # (50 s of it); 50 + 18 = 68 s
    assert pair.time_to_95(dict(info, lag=1)) == 68.0
    assert pair.time_to_95(dict(info, lag=0)) == 18.0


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

    def curves(out_dir):
        os.makedirs(out_dir, exist_ok=True)
        with open(os.path.join(out_dir, "curves.csv"), "w") as f:
            f.write("seed,iteration,wall_s\n0,1,1.0\n")

    class FakeRun:  # a TrainingRun of one chunk
        def __init__(self, config, seeds, out_dir, **kw):
            calls.append((config.task, config.iterations, False))
            self.config, self.out_dir, self.done, self.compile_s = (
                config, out_dir, False, 0.5)

        def step(self):
            self.done = True

        def finish(self):
            curves(self.out_dir)

        def close(self):
            pass

    def fake(config, seeds, out_dir, resume=False, **kw):
        calls.append((config.task, config.iterations, resume))
        curves(out_dir)

    monkeypatch.setattr(driver, "TrainingRun", FakeRun)
    monkeypatch.setattr(driver, "run_training", fake)
    monkeypatch.setattr(driver, "check_seeds", lambda s: s)
    info = pair.train_pair(0, str(tmp_path / "full"), budget="full", handover=False,
                           progress=False)
    assert calls == [("balance", 5000, False), ("swingup", 18000, False),
                     ("swingup", 24000, True)]
    assert info["wall_s"] == {"balance": 1.5, "swingup": 1.5} and info["lag"] == 0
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
    a, b = short["swingup"].to_dict(), full["swingup"].to_dict()
    assert {k for k in a if a[k] != b[k]} == {"iterations", "num_envs",
                                              "actor_cooldown", "mirror", "env"}
    assert {k for k in a["env"] if a["env"][k] != b["env"][k]} == {"hanging_starts"}
    assert short["swingup"].num_envs == 1024 and full["swingup"].num_envs == 32
    assert short["swingup"].mirror and not full["swingup"].mirror
    assert short["swingup"].env.hanging_starts == 0.2
    assert full["swingup"].env.hanging_starts == 0.0
    assert not short["balance"].mirror
    # the balancer: the same run but for its wider cart start, the lab's sensor
    # noise and Table 2's gamma
    a, b = short["balance"].to_dict(), full["balance"].to_dict()
    assert {k for k in a if a[k] != b[k]} == {"env", "gamma"}
    assert short["balance"].gamma == 0.95 and full["balance"].gamma == 0.98
    assert {k for k in a["env"] if a["env"][k] != b["env"][k]} == {
        "start", "sensor_noise_std"}
    assert short["balance"].env.sensor_noise_std == LAB_NOISE_STD
    assert short["balance"].env.start_ranges == {"x": (-0.15, 0.15),
                                                 "x_dot": (-0.5, 0.5)}
    assert full["balance"].env.start_ranges["x"] == (-0.1, 0.1)
    assert pair.LAG == {"short": 2, "full": None}
