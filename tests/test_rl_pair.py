"""`jaxpole.rl.pair.train_pair`: the two agents of a recipe, the balancer handed
over to the swing-up run as a value, side by side or after it."""

import os

import pytest

from jaxpole.rl import pair, pair_cli, recipes
from tests._tiny import GROUP, T


def test_no_other_recipe_tables():
    assert not os.path.isdir(os.path.join(os.path.dirname(pair.__file__), "..", "..",
                                          "train", "configs"))
    for name in ("RECIPE", "ITERATIONS", "SHORT", "CYCLES", "LAG", "BUDGETS",
                 "pair_configs", "trained_iterations"):
        assert not hasattr(pair, name), name  # one registry: jaxpole.rl.recipes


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
             for task, cfg in recipes.get().configs().items()}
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


@pytest.mark.slow  # ~160 s / ~30 s cold; `make test-all` runs it
def test_train_pair_hands_over_to_the_balancer_side_by_side_or_after_it(tmp_path):
    import json

    from jaxpole.rl.driver import run_training
    from jaxpole.rl.envs import load_balancer

    small = _small_pair()
    after = pair.train_pair(0, str(tmp_path / "after"), configs=small, lag=None,
                            progress=False)
    with open(after["swingup"] + ".json") as f:
        meta = json.load(f)
    assert "handover" not in meta["config"]["env"]  # no path the trainer reads
    assert meta["balancer"] == dict(
        hidden=[128, 200], layer_norm=True, obs_history=1, force_limit=6.0,
        source=dict(trained_beside="../balance", seed=0,
                    handed_over="the balancer's final actor"))
    assert after["lag"] == small["balance"].num_chunks
    assert set(after["wall_s"]) == {"swingup", "balance"}
    # lag None: the bits of training the two one after the other, the swing-up
    # agent behind the exported balancer
    seq = tmp_path / "seq"
    run_training(small["balance"], [0], str(seq / "balance"), progress=False)
    prefix = str(seq / "balance" / "policy_seed0" / "balance")
    run_training(small["swingup"], [0], str(seq / "swingup"), progress=False,
                 balancer=load_balancer(prefix))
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
        pair_cli.main(["0", str(tmp_path / "p"), *bad])
    assert err.value.code == 2
    assert "is invalid" in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "p")


@GROUP
def test_three_seeds_each_behind_its_own_balancer_are_one_compiled_program(
        tmp_path, monkeypatch):
    """A sweep of swing-up seeds, each handing over to its own balancer (a
    `Balancer` value each, one architecture): the chunk is traced and compiled
    once (XLA's compilations counted by name), and every seed's steps run that
    one program."""
    import json

    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxpole.rl import train
    from jaxpole.rl.config import EnvConfig, TrainConfig
    from jaxpole.rl.driver import TrainingRun
    from jaxpole.rl.envs import Balancer, actor_force_of

    apply = actor_force_of(TrainConfig(task="balance", hidden=(8, 8)), 6.0)
    balancers = [Balancer(weights=apply.net.init(jax.random.key(k), jnp.zeros(5)),
                          apply=apply) for k in range(3)]
    # the tiny run behind a balancer, as in test_rl_train's two_balancers: one
    # program, compiled at most once per test process (compile_once)
    cfg = T.replace(env=EnvConfig(
        noise_variance=0.0, start=dict(theta=[-0.15, 0.15], theta_dot=[0.0, 0.0])))
    traces, compiles, real = [], [], train.make_train

    def counted_make_train(*a, **k):
        tr = real(*a, **k)

        def chunk(ts):
            traces.append(1)  # a Python side effect: once per trace
            return tr.chunk(ts)

        return tr._replace(chunk=chunk)

    def listener(event, duration, **kw):
        if event == "/jax/core/compile/backend_compile_duration":
            compiles.append(kw.get("fun_name"))

    monkeypatch.setattr(train, "make_train", counted_make_train)
    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        with TrainingRun(cfg, [0, 1, 2], str(tmp_path / "sweep"), progress=False,
                         balancer=balancers, balancer_source=["a", "b", "c"]) as run:
            # traced and compiled at most once (neither: this process compiled
            # the same program before, for test_rl_train's two balancers)
            assert len(traces) <= 1 and compiles.count("jit(chunk)") <= 1
            traced = len(traces)
            compiled = compiles.count("jit(chunk)")
            while not run.done:
                run.step()
            # every seed's chunks ran the one program: no other trace or compile
            assert len(traces) == traced and compiles.count("jit(chunk)") == compiled
            for state, b in zip(run.states, balancers, strict=True):
                for x, y in zip(jax.tree_util.tree_leaves(state.env_params.weights),
                                jax.tree_util.tree_leaves(b.weights), strict=True):
                    assert np.array_equal(x, y)  # each seed behind its own
            run.finish()
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    w = [np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves(b.weights)])
         for b in balancers]
    assert not np.array_equal(w[0], w[1]) and not np.array_equal(w[1], w[2])
    with open(tmp_path / "sweep" / "config.json") as f:
        record = json.load(f)
    assert record["balancer"] == dict(hidden=[8, 8], layer_norm=False,
                                      obs_history=1, force_limit=6.0,
                                      source=["a", "b", "c"])
    with pytest.raises(ValueError, match="one Balancer per seed"):
        TrainingRun(cfg, [0, 1], str(tmp_path / "bad"), balancer=balancers)
