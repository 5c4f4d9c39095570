"""`jaxpole.rl.recipes`: each recipe the paper's config plus departures with reasons,
the default the shipped pair's configs, and every entry point building the
registry's configs (parsed, not trained)."""

import argparse
import json
import os
import subprocess
import sys
from types import SimpleNamespace

import jax
import pytest

from jaxpole.rl import recipes
from jaxpole.rl.config import TrainConfig, paper_config
from jaxpole.rl.policy import SHIPPED

ROOT = os.path.join(os.path.dirname(__file__), "..")
LOOP = {"iterations", "chunk_iterations"}


def _without_handover(config: dict) -> dict:
    config = json.loads(json.dumps(config))
    config["env"].pop("handover", None)  # the path it was read from, once
    return config


@pytest.mark.parametrize("task", recipes.TASKS)
def test_the_default_recipe_is_the_shipped_pairs_config(task):
    with open(os.path.join(SHIPPED, f"{task}.json")) as f:
        meta = json.load(f)
    config = recipes.get().config(task)
    assert config.to_dict() == _without_handover(meta["config"])
    assert TrainConfig.from_dict(_without_handover(meta["config"])) == config
    assert recipes.get(recipes.DEFAULT) is recipes.get() is recipes.RECIPES["shipped"]
    # what the export records comes from the training env: 6 N, 0.02 s steps
    assert (meta["force_limit"], meta["period"]) == (6.0, 0.02)


@pytest.mark.parametrize("name", sorted(recipes.RECIPES))
def test_every_departure_has_a_reason_and_departs_and_nothing_else_does(name):
    rec = recipes.get(name)
    for task in recipes.TASKS:
        mine, paper = rec.config(task).flat_dict(), paper_config(task).flat_dict()
        deps = rec.departures.get(task, ())
        for d in deps:
            assert d.reason.strip() and "\n" not in d.reason, d
            assert mine[d.field] != paper[d.field], d  # a real departure
            assert json.loads(json.dumps(mine[d.field])) == d.value
        fields = [d.field for d in deps]
        assert len(fields) == len(set(fields))  # each written once
        differ = {k for k in mine if mine[k] != paper[k]} - LOOP
        assert differ == set(fields), (task, differ ^ set(fields))
        assert {k: mine[k] for k in LOOP} == dict(rec.lengths[task])
    for d in rec.departures.get("pair", ()):
        assert d.reason.strip() and rec.pair()[d.field] != recipes.PAIR_FIELDS[d.field]


def test_the_paper_recipe_is_table2_as_written_at_the_papers_episode_counts():
    rec = recipes.get("paper")
    assert not any(rec.departures.values()) and rec.pair() == recipes.PAIR_FIELDS
    # 1000 swing-up / 500 balancing episodes of 500 steps over 256 environments
    # = 1953 / 977 iterations, in whole chunks of 100
    for task, iterations in (("swingup", 2000), ("balance", 1000)):
        assert rec.config(task) == paper_config(task, iterations=iterations)
        assert rec.config(task).env.noise_variance == 0.01


def test_names_aliases_and_refusals():
    assert recipes.get("short") is recipes.get("shipped")  # its older name
    assert set(recipes.NAMES) == {"shipped", "paper", "short"}
    for bad in ("full", "long", None):
        with pytest.raises(ValueError, match="is unknown: choose one of"):
            recipes.get(bad)
    assert recipes.get().pair() == {"handover": True, "lag": 2}
    with pytest.raises(ValueError, match="one-line reason"):
        recipes.Recipe("x", "", recipes.get().lengths, {"balance": (
            recipes.Departure("gamma", 0.9, " "),)})
    with pytest.raises(ValueError, match="unknown TrainConfig field"):
        recipes.Recipe("x", "", recipes.get().lengths, {"balance": (
            recipes.Departure("bogus", 1, "a reason"),)})


@pytest.mark.parametrize("agent", recipes.TASKS)
def test_ablation_rows_are_the_departures_set_back_to_table2(agent):
    rec = recipes.get()
    rows = rec.ablation_rows(agent)
    deps = rec.departures[agent]
    pair = rec.departures["pair"] if agent == "swingup" else ()
    assert list(rows) == ["recipe", *(d.field for d in deps),
                          *("pair." + d.field for d in pair)]
    base, paper = rec.config(agent).flat_dict(), paper_config(agent).flat_dict()
    for d in deps:
        changed = rec.config(agent).replace(**rows[d.field]).flat_dict()
        moved = {k for k in changed if changed[k] != base[k]}
        assert moved == {d.field, *d.revert_with}
        assert all(changed[k] == paper[k] for k in moved)
    for d in pair:
        assert rows["pair." + d.field] == {"pair": {d.field: recipes.PAIR_FIELDS[
            d.field]}}


def test_the_reports_departures_are_the_registrys():
    from jaxpole.experiments.report import _departures

    rec = recipes.get()
    lines = _departures()
    every = [(a, d) for a in recipes.AGENTS for d in rec.departures.get(a, ())]
    assert len(lines) == len(every)
    for line, (agent, d) in zip(lines, every, strict=True):
        assert line.startswith(f"- {agent}: `{d.field}` ") and d.reason in line
    assert "`num_envs` 256 -> 1024" in lines[0]
    assert _departures("paper") == ["- none: Table 2 as written."]


# -- the entry points -------------------------------------------------------------


def _train_args(*argv):
    from jaxpole.rl.cli import register

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    return parser.parse_args(["train", "--out", "unused", *argv])


def test_jaxpole_train_builds_the_registrys_configs(tmp_path):
    from jaxpole.rl.cli import build_balancer, build_config
    from jaxpole.rl.envs import Balancer

    assert build_config(_train_args()) == recipes.get().config("swingup")
    assert build_config(_train_args("--task", "balance")) == recipes.get().config(
        "balance")
    for name in recipes.NAMES:
        for task in recipes.TASKS:
            assert build_config(_train_args("--recipe", name, "--task", task)) == (
                recipes.get(name).config(task))
    cfg = tmp_path / "c.json"  # a file's task picks the agent; --set goes last
    cfg.write_text(json.dumps({"task": "balance", "gamma": 0.9}))
    assert build_config(_train_args("--config", str(cfg), "--set", "tau=0.01")) == (
        recipes.get().config("balance").replace(gamma=0.9, tau=0.01))
    cfg.write_text(json.dumps({"env": {"handover": "x"}}))
    with pytest.raises(ValueError, match="handover = 'x' is not a config field"):
        build_config(_train_args("--config", str(cfg)))
    # the default recipe's swing-up agent trains behind a balancer: one is asked for
    args = _train_args()
    with pytest.raises(ValueError, match="--balancer: recipe 'shipped' trains"):
        build_balancer(args, build_config(args))
    args = _train_args("--balancer", "none")
    assert build_balancer(args, build_config(args)) == (None, None)
    args = _train_args("--balancer", os.path.join(SHIPPED, "balance"))
    balancer, source = build_balancer(args, build_config(args))
    assert isinstance(balancer, Balancer) and source.endswith("balance")
    args = _train_args("--task", "balance", "--balancer", "x")
    with pytest.raises(ValueError, match="only the swing-up agent hands over"):
        build_balancer(args, build_config(args))
    args = _train_args("--recipe", "paper")  # the paper trained it alone
    assert build_balancer(args, build_config(args)) == (None, None)
    with pytest.raises(SystemExit):
        _train_args("--preset", "paper")  # gone: --recipe paper


class _Stop(Exception):
    pass


def _capture_pair(monkeypatch):
    """Patch the driver so that `train_pair` records the configs (and the
    swing-up run's balancer) it would train, and stops there."""
    from jaxpole.rl import driver

    seen = {}

    class FakeRun:
        def __init__(self, config, seeds, out_dir, **kw):
            seen[config.task] = (config, kw)
            if config.task == "swingup":
                raise _Stop
            self.config = config
            self.states = [SimpleNamespace(agent=SimpleNamespace(actor={"w": 0}))]

        def close(self):
            pass

    monkeypatch.setattr(driver, "TrainingRun", FakeRun)
    return seen


def test_python_m_pair_and_train_pair_build_the_registrys_configs(
        tmp_path, monkeypatch):
    from jaxpole.rl import pair, pair_cli

    seen = _capture_pair(monkeypatch)
    with pytest.raises(_Stop):
        pair_cli.main(["0", str(tmp_path / "a"), "--n", "0"])
    configs = {t: c for t, (c, _) in seen.items()}
    assert configs == recipes.get().configs()
    balancer = seen["swingup"][1]["balancer"]  # the balancer is passed as a value
    assert balancer.weights == {"w": 0} and balancer.history == 1
    assert seen["swingup"][1]["balancer_source"]["trained_beside"] == "../balance"
    seen.clear()
    with pytest.raises(_Stop):
        pair_cli.main(["0", str(tmp_path / "b"), "--recipe", "paper", "--n", "0"])
    assert {t: c for t, (c, _) in seen.items()} == recipes.get("paper").configs()
    assert "balancer" not in seen["swingup"][1]  # the paper's: trained apart
    seen.clear()
    with pytest.raises(_Stop):
        pair.train_pair(0, str(tmp_path / "c"))
    assert {t: c for t, (c, _) in seen.items()} == recipes.get().configs()


def test_jaxpole_study_trains_the_registrys_recipe(tmp_path, monkeypatch):
    from jaxpole.cli import build_parser
    from jaxpole.experiments import cli, rl_stage

    args = build_parser().parse_args(["study", "--out", str(tmp_path / "r")])
    cfg = cli._config(args)
    assert cfg.recipe == recipes.DEFAULT
    args = build_parser().parse_args(["study", "--budget", "paper"])
    assert cli._config(args).recipe == "paper"
    called = {}

    def fake(seed, out, **kw):
        called.update(kw)
        raise _Stop

    monkeypatch.setattr(rl_stage, "train_pair", fake)
    with pytest.raises(_Stop):
        rl_stage.run(cfg, str(tmp_path), jax.random.key(0), lambda m: None)
    assert called["recipe"] == recipes.DEFAULT


def test_train_pair_sh_defaults_to_the_registrys_default(tmp_path):
    fake = tmp_path / "py"
    fake.write_text("#!/bin/sh\necho \"$@\"\n")
    fake.chmod(0o755)
    script = os.path.join(ROOT, "train", "train_pair.sh")
    env = dict(os.environ, PYTHON=str(fake))
    run = lambda *a: subprocess.run(["bash", script, *a], env=env, check=True,  # noqa
                                    capture_output=True, text=True).stdout.split()
    assert run() == ["-m", "jaxpole.rl.pair_cli", "0", "runs/pair_seed0"]
    assert run("3", "o", "paper") == ["-m", "jaxpole.rl.pair_cli", "3", "o", "--recipe",
                                      "paper"]


def test_bench_train_defaults_to_the_registrys_default(monkeypatch):
    sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
    try:
        import bench_train
    finally:
        sys.path.pop(0)
    called = []

    def fake(seed, plants, recipe, configs=None):
        called.append((recipe, configs))
        return {"reached_s": None, "total_s": 0.0}

    monkeypatch.setattr(bench_train, "pair_time_to_95", fake)
    monkeypatch.setattr(bench_train, "enable_compilation_cache", lambda: None)
    bench_train.main(["--no-compile", "--seeds", "0", "--envs"])
    (recipe, none), (_, paper) = called
    assert recipe == recipes.DEFAULT and none is None
    shipped = recipes.get().configs()
    assert paper == {t: paper_config(t, iterations=c.iterations,
                                     chunk_iterations=c.chunk_iterations)
                     for t, c in shipped.items()}
