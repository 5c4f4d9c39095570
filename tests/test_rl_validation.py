"""Greedy validation and keep-best selection during DDPG training
(`jaxpole.rl.validation`, `jaxpole.rl.train.Best`)."""

import json
import os

import jax
import numpy as np
import pytest

from jaxpole.evaluate import evaluate
from jaxpole.rl.config import TrainConfig, stable_config
from jaxpole.rl.policy import SHIPPED, controller_from_files
from jaxpole.rl.train import make_train
from jaxpole.rl.validation import make_validation, validation_set

TINY = dict(num_envs=4, iterations=40, chunk_iterations=10, buffer_size=512,
            warmup_steps=16, batch_size=8, hidden=(16, 16))


def _leaves_equal(a, b):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb) and all(
        np.array_equal(x, y) for x, y in zip(la, lb, strict=True)
    )


def test_validation_does_not_change_what_is_trained():
    key = jax.random.key(5)
    plain, _ = jax.jit(make_train(TrainConfig(**TINY)).train)(key)
    with_val, m = jax.jit(
        make_train(TrainConfig(**TINY, validation_plants=4)).train
    )(key)
    assert plain.best is None
    assert _leaves_equal(plain.agent, with_val.agent)
    assert m["validation_success"].shape == (TINY["iterations"],)
    assert 0.0 <= float(with_val.best.score) <= 1.0


def test_best_actor_is_the_argmax_over_chunks_last_on_ties():
    # A synthetic score that varies from chunk to chunk: the kept actor must be the
    # one recorded at the highest score (the latest of equal scores).
    def score(actor):
        total = sum(jax.numpy.sum(x) for x in jax.tree_util.tree_leaves(actor))
        return jax.numpy.round(jax.numpy.sin(1e4 * total) * 2.0) / 2.0

    cfg = TrainConfig(**TINY)
    tr = make_train(cfg, validate=score)
    chunk = jax.jit(tr.chunk)
    ts = jax.jit(tr.init)(jax.random.key(0))
    actors, scores = [], []
    for _ in range(cfg.num_chunks):
        ts, m = chunk(ts)
        actors.append(ts.agent.actor)
        scores.append(float(m["validation_success"][-1]))
        assert float(score(ts.agent.actor)) == scores[-1]
    best = max(range(len(scores)), key=lambda i: (scores[i], i))
    assert float(ts.best.score) == scores[best]
    assert int(ts.best.iteration) == (best + 1) * cfg.chunk_iterations
    assert _leaves_equal(ts.best.actor, actors[best])
    assert len(set(scores)) > 1, "the synthetic score should vary across chunks"


def _score(actor):
    total = sum(jax.numpy.sum(x) for x in jax.tree_util.tree_leaves(actor))
    return jax.numpy.round(jax.numpy.sin(1e4 * total) * 4.0) / 4.0


def test_validation_every_and_from_pick_the_argmax_of_the_due_actors():
    # Reference: the actors after every 5 iterations of an unvalidated run (chunks
    # of 5). Validated run: chunks of 10, validation every 5 from iteration 15; the
    # kept actor must be the best-scoring due actor (the latest of equal scores).
    ref = make_train(TrainConfig(**dict(TINY, chunk_iterations=5)))
    chunk = jax.jit(ref.chunk)
    ts = jax.jit(ref.init)(jax.random.key(0))
    actors = []
    for _ in range(TINY["iterations"] // 5):
        ts, _ = chunk(ts)
        actors.append(ts.agent.actor)
    scores = [float(_score(a)) for a in actors]
    due = [i for i in range(len(actors)) if (i + 1) * 5 >= 15]
    best = max(due, key=lambda i: (scores[i], i))
    cfg = TrainConfig(**TINY, validation_every=5, validation_from=15)
    got, m = jax.jit(make_train(cfg, validate=_score).train)(jax.random.key(0))
    assert _leaves_equal(got.agent.actor, actors[-1])  # training unchanged
    assert int(got.best.iteration) == (best + 1) * 5
    assert float(got.best.score) == scores[best]
    assert _leaves_equal(got.best.actor, actors[best])
    v = np.asarray(m["validation_success"])
    assert np.isnan(v[:10]).all()  # validations at 5 and 10 are not due
    np.testing.assert_array_equal(v[10:15], scores[2])  # the one at iteration 15
    np.testing.assert_array_equal(v[35:], scores[7])
    assert len({scores[i] for i in due}) > 1, "the score should vary"
    with pytest.raises(ValueError, match="validation_every"):
        TrainConfig(**TINY, validation_every=3)
    with pytest.raises(ValueError, match="validation_from"):
        TrainConfig(**TINY, validation_plants=4, validation_from=40)


def test_averaged_actor_is_the_polyak_average_and_a_keep_best_candidate():
    # actor_average = r keeps avg <- avg + r (actor - avg) once per iteration, from
    # the initial actor: checked against a NumPy recursion over the actors recorded
    # iteration by iteration. The online training is unchanged by it, and keep-best
    # takes the averaged actor when it scores higher.
    rate = 0.2

    def score(actor):  # the averaged actor is smoother: smaller kernels score higher
        return 1.0 / sum(jax.numpy.sum(x**2) for x in jax.tree_util.tree_leaves(actor))

    tiny = dict(TINY, chunk_iterations=1, iterations=30, validation_plants=1)
    plain = make_train(TrainConfig(**tiny), validate=score)
    tr = make_train(TrainConfig(**tiny, actor_average=rate), validate=score)
    chunk, chunk_plain = jax.jit(tr.chunk), jax.jit(plain.chunk)
    ts = jax.jit(tr.init)(jax.random.key(3))
    ts_plain = jax.jit(plain.init)(jax.random.key(3))
    avg = [np.asarray(x, np.float64) for x in jax.tree_util.tree_leaves(ts.agent.actor)]
    picked_average = False
    for _ in range(tiny["iterations"]):
        ts, m = chunk(ts)
        ts_plain, _ = chunk_plain(ts_plain)
        leaves = jax.tree_util.tree_leaves(ts.agent.actor)
        avg = [
            a + rate * (np.asarray(x, np.float64) - a)
            for a, x in zip(avg, leaves, strict=True)
        ]
        for a, x in zip(avg, jax.tree_util.tree_leaves(ts.average), strict=True):
            np.testing.assert_allclose(x, a, rtol=1e-5, atol=1e-6)
        assert float(m["validation_average"][-1]) == pytest.approx(
            float(score(ts.average)), rel=1e-6
        )
        picked_average |= _leaves_equal(ts.best.actor, ts.average) and not (
            _leaves_equal(ts.best.actor, ts.agent.actor)
        )
        assert _leaves_equal(ts.agent, ts_plain.agent)
    assert float(ts.best.score) == max(
        float(score(ts.average)), float(ts.best.score)
    )
    assert picked_average
    assert not _leaves_equal(ts.average, ts.agent.actor)  # the updates did move it


@pytest.mark.parametrize("value", [-0.1, 1.0, float("nan")])
def test_bad_actor_average_is_rejected(value):
    with pytest.raises(ValueError, match="TrainConfig.actor_average"):
        TrainConfig(validation_plants=4, actor_average=value)
    with pytest.raises(ValueError, match="needs validation_plants"):
        TrainConfig(actor_average=0.01)


@pytest.mark.parametrize("task", ["swingup", "balance"])
def test_validation_score_equals_jaxpole_evaluate(task):
    # The shipped actors give non-trivial scores; the in-training validation must
    # agree with the public evaluation of the same controller on the same episodes:
    # the balancer alone, and the swing-up agent with the balancer handed over to
    # (the composite, `load_policy()`).
    from jaxpole.rl.checkpoint import load_actor
    from jaxpole.rl.policy import load_policy

    balance = os.path.join(SHIPPED, "balance")
    handover = balance if task == "swingup" else None
    params, meta = load_actor(os.path.join(SHIPPED, task))
    cfg = stable_config(task=task, validation_plants=12, handover=handover,
                        obs_history=int(meta.get("obs_history", 1)))
    score = make_validation(cfg)
    plants, states0, _ = validation_set(cfg)
    duration = 20.0 if task == "swingup" else 10.0
    ctrl = load_policy() if task == "swingup" else controller_from_files(balance)
    m = evaluate(ctrl, plants, jax.random.key(0), states0=states0, duration=duration)
    expected = float(np.mean(np.asarray(m.success)))
    assert float(jax.jit(score)(params)) == pytest.approx(expected, abs=1e-6)
    assert 0.0 < expected  # the check is not vacuous


def test_paper_ekf_validation_equals_jaxpole_evaluate_of_the_filtered_composite():
    # The same episodes (plants, and the noise keys: evaluate splits its key as the
    # validation set does) scored by the public API: the shipped composite behind
    # the EKF on the nominal plant, at the paper's noise.
    from jaxpole.controllers import make_filtered
    from jaxpole.params import nominal
    from jaxpole.plant import paper_sensor_noise
    from jaxpole.rl.checkpoint import load_actor
    from jaxpole.rl.policy import load_policy

    n = 64
    params, meta = load_actor(os.path.join(SHIPPED, "swingup"))
    cfg = stable_config(task="swingup", validation_plants=n,
                        handover=os.path.join(SHIPPED, "balance"),
                        obs_history=int(meta.get("obs_history", 1)),
                        validation_sensing="paper_ekf")
    plants, _, keys = validation_set(cfg)
    k_eps = jax.random.split(jax.random.key(cfg.validation_seed), 3)[2]
    np.testing.assert_array_equal(jax.random.key_data(keys),
                                  jax.random.key_data(jax.random.split(k_eps, n)))
    noise = paper_sensor_noise()
    ctrl = make_filtered(load_policy(), nominal(), noise)
    m = evaluate(ctrl, plants, k_eps, realism=noise)
    expected = float(np.sum(np.asarray(m.success)))
    got = float(jax.jit(make_validation(cfg))(params)) * n
    clean = make_validation(cfg.replace(validation_sensing="none"))
    raw = float(jax.jit(clean)(params)) * n
    # Under this noise a marginal episode can flip with the float rounding of a
    # differently fused program: the same controller on the same keys gave 45 and
    # 47 of 48 through evaluate and through the validation. Measured here (64
    # plants): 61 through evaluate, 60 through the validation, 63 without noise.
    # So the two agree to two episodes, and the noise is applied (fewer successes
    # than without it).
    assert abs(got - expected) <= 2 + 1e-4
    assert 58 <= expected <= 62
    assert got < raw - 0.5


def test_validation_sensing_must_be_known():
    with pytest.raises(ValueError, match="TrainConfig.validation_sensing"):
        TrainConfig(validation_sensing="paper")


def test_validation_set_is_fixed_and_apart_from_training_seed():
    a = validation_set(TrainConfig(**TINY, validation_plants=4))
    b = validation_set(TrainConfig(**TINY, validation_plants=4))
    c = validation_set(TrainConfig(**TINY, validation_plants=4, validation_seed=7))
    assert _leaves_equal(a[0], b[0])
    assert not _leaves_equal(a[0], c[0])


@pytest.mark.parametrize("field,value", [("validation_plants", -1),
                                         ("validation_plants", 2.5),
                                         ("validation_seed", -3),
                                         ("validation_plants", True)])
def test_bad_validation_settings_are_rejected(field, value):
    with pytest.raises(ValueError, match=f"TrainConfig.{field}"):
        TrainConfig(**{field: value})


def test_cli_exports_the_best_and_the_last_actor(tmp_path):
    from jaxpole.rl.cli import run_training

    cfg = TrainConfig(**TINY, validation_plants=4)
    ts, rows = run_training(cfg, [0], str(tmp_path), progress=False)
    pol = tmp_path / "policy_seed0"
    meta = json.loads((pol / "swingup.json").read_text())
    assert meta["selected"]["iteration"] == int(ts.best.iteration)
    assert meta["selected"]["validation_success"] == pytest.approx(
        float(ts.best.score))
    assert (pol / "swingup_last.npz").is_file()
    assert "validation_success" in rows[-1]
    header = (tmp_path / "curves.csv").read_text().splitlines()[0]
    assert "validation_success" in header


def test_actor_force_feedforward_hand_values():
    from jaxpole.rl.networks import actor_force

    a = jax.numpy.array([-1.0, -0.5, -0.05, 0.0, 0.01, 0.05, 0.5, 1.0])
    got = np.asarray(actor_force(a, 6.0, 2.0))
    want = np.clip(6.0 * np.asarray(a) + 2.0 * np.tanh(np.asarray(a) / 0.05), -6, 6)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)
    assert got[3] == 0.0 and got[0] == -6.0 and got[-1] == 6.0
    # a = 0.05 commands 0.3 + 2 tanh(1) = 1.823 N: beyond a 1.8 N Coulomb friction
    assert got[5] == pytest.approx(0.3 + 2.0 * np.tanh(1.0), rel=1e-6)
    np.testing.assert_array_equal(np.asarray(actor_force(a, 6.0)), 6.0 * np.asarray(a))


def test_exported_policy_applies_its_feedforward(tmp_path):
    from jaxpole.env import features
    from jaxpole.rl.checkpoint import export_policy
    from jaxpole.rl.networks import Actor, actor_force

    actor = Actor(hidden=(16, 16))
    p = actor.init(jax.random.key(0), jax.numpy.zeros(5))
    export_policy(str(tmp_path / "swingup"), p,
                  dict(task="swingup", hidden=[16, 16], layer_norm=False,
                       action_friction=1.5))
    ctrl = controller_from_files(str(tmp_path / "swingup"))
    obs = jax.numpy.array([0.01, 0.0, 3.0, 0.1])
    f, _ = ctrl.act(ctrl.init(jax.random.key(0)), obs, jax.random.key(1))
    a = actor.apply(p, features(obs))
    assert float(f) == pytest.approx(float(actor_force(a, 6.0, 1.5)), rel=1e-5)
    assert float(f) != pytest.approx(float(6.0 * a), rel=1e-3)
    with pytest.raises(ValueError, match="TrainConfig.action_friction"):
        TrainConfig(action_friction=-1.0)


def _export_constant_actor(path, a):
    """An exported actor whose output is tanh(b) = a everywhere (zero weights)."""
    from jaxpole.rl.checkpoint import export_policy
    from jaxpole.rl.networks import Actor

    actor = Actor(hidden=(8, 8))
    p = actor.init(jax.random.key(0), jax.numpy.zeros(5))
    p = jax.tree_util.tree_map(jax.numpy.zeros_like, p)
    p["params"]["Dense_2"]["bias"] = jax.numpy.full_like(
        p["params"]["Dense_2"]["bias"], np.arctanh(a))
    export_policy(str(path), p, dict(task="balance", hidden=[8, 8], layer_norm=False))
    return str(path)


def test_handover_actor_drives_the_env_near_the_top_only(tmp_path):
    from jaxpole import env as envlib

    bal = _export_constant_actor(tmp_path / "balance", 0.25)  # 1.5 N
    cfg = TrainConfig(**{**TINY, "iterations": 1, "chunk_iterations": 1},
                      handover=bal, noise_variance=0.0)
    tr = make_train(cfg)
    ts = jax.jit(tr.init)(jax.random.key(2))
    # envs 0, 1 near the top, 2, 3 hanging with the cart moving (kinetic friction)
    states = jax.numpy.array([[0.0, 0.0, 0.1, 0.0], [0.05, 0.1, -0.12, 0.5],
                              [0.0, 0.5, 3.0, 0.0], [0.0, -0.5, -3.0, 1.0]])
    ts = ts.replace(env_state=ts.env_state.replace(state=states),
                    obs=envlib.features(states))
    ts1, _ = jax.jit(tr.chunk)(ts)
    # replay the step by hand with the trainer's key split
    _, k_noise, k_env, _ = jax.random.split(ts.key, 4)
    step = jax.vmap(envlib.step, in_axes=(0, 0, 0, None))
    keys = jax.random.split(k_env, 4)
    near = np.array([True, True, False, False])
    out_bal = step(keys, ts.env_state, jax.numpy.full((4,), 1.5), tr.env_params)
    np.testing.assert_allclose(np.asarray(ts1.env_state.state)[near],
                               np.asarray(out_bal[1].state)[near], rtol=1e-6)
    # away from the top the agent's (noisy) action drives it, not the balancer
    assert not np.allclose(np.asarray(ts1.env_state.state)[~near],
                           np.asarray(out_bal[1].state)[~near])
    with pytest.raises(ValueError, match="TrainConfig.handover"):
        TrainConfig(handover=str(tmp_path / "missing"))


def test_train_pair_trains_the_balancer_first_and_hands_over_to_it(tmp_path,
                                                                   monkeypatch):
    from jaxpole.rl import pair
    from jaxpole.rl.checkpoint import load_actor
    from jaxpole.rl.cli import run_training

    tiny = {
        "swingup": TrainConfig(**TINY, task="swingup", validation_plants=8),
        "balance": TrainConfig(**TINY, task="balance"),
    }
    monkeypatch.setattr(pair, "pair_configs", lambda budget: tiny)
    assert len(jax.devices()) >= 2  # so the candidates train side by side
    info = pair.train_pair(0, str(tmp_path), budget="short", progress=False)
    assert json.loads((tmp_path / "balance" / "config.json").read_text())[
        "config"]["handover"] is None
    assert os.path.isfile(info["balance"] + ".npz")
    assert set(info["candidates"]) == set(pair.CANDIDATES) == {"state", "estimate"}
    scores = {}
    for name, cand in info["candidates"].items():
        log = json.loads((tmp_path / f"swingup_{name}" / "config.json").read_text())
        assert log["config"]["handover"] == info["balance"]
        want = tiny["swingup"].replace(handover=info["balance"],
                                       **pair.CANDIDATES[name])
        assert log["config"] == json.loads(want.to_json())
        selected = json.loads(open(cand["swingup"] + ".json").read())["selected"]
        if name == "estimate":
            # trained beside the other candidate on the second device, validated
            # there: the same actor, iteration and score as the same configuration
            # trained alone (first device, validated on the second)
            run_training(want, [0], str(tmp_path / "alone"), progress=False)
            alone = str(tmp_path / "alone" / "policy_seed0" / "swingup")
            assert _leaves_equal(load_actor(cand["swingup"])[0], load_actor(alone)[0])
            assert selected == json.loads(open(alone + ".json").read())["selected"]
        scores[name] = selected["validation_success"]
        assert cand["validation_success"] == scores[name]
    assert info["choice"] == pair.choose_candidate(scores)
    assert info["validation_success"] == scores
    assert info["swingup"] == info["candidates"][info["choice"]]["swingup"]
    meta = json.loads(open(info["swingup"] + ".json").read())
    assert meta["candidates"]["kept"] == info["choice"]
    assert meta["candidates"]["validation_success"] == scores
    assert info["curves"]["swingup"] == info["candidates"][info["choice"]]["curves"]


def test_train_pair_finishes_the_other_candidate_when_one_fails(tmp_path,
                                                                monkeypatch):
    # a candidate that stops (e.g. at a non-finite loss) raises out of train_pair,
    # but only after the other candidate has finished and exported its actor
    from jaxpole.rl import cli, pair

    tiny = {t: TrainConfig(**TINY, task=t) for t in ("swingup", "balance")}
    monkeypatch.setattr(pair, "pair_configs", lambda budget: tiny)
    real = cli.run_training

    def failing(config, seeds, out_dir, **kw):
        if out_dir.endswith("swingup_estimate"):
            raise FloatingPointError("non-finite critic loss at update 7")
        return real(config, seeds, out_dir, **kw)

    monkeypatch.setattr(cli, "run_training", failing)
    with pytest.raises(FloatingPointError, match="update 7") as err:
        pair.train_pair(0, str(tmp_path), budget="short", progress=False)
    assert "swing-up candidate 'estimate'" in "".join(err.value.__notes__)
    assert (tmp_path / "swingup_state" / "policy_seed0" / "swingup.npz").is_file()


def test_choose_candidate_keeps_the_best_score_and_the_first_of_ties():
    from jaxpole.rl.pair import choose_candidate

    assert choose_candidate({"state": 0.9, "estimate": 0.95}) == "estimate"
    assert choose_candidate({"state": 0.95, "estimate": 0.9}) == "state"
    assert choose_candidate({"state": 0.95, "estimate": 0.95}) == "state"
    assert choose_candidate({"a": None, "b": 0.1}) == "b"
    assert choose_candidate({"a": 0.0, "b": None}) == "a"
    assert choose_candidate({"a": None, "b": None}) == "a"


def test_paper_ekf_setting_puts_the_filter_in_front_of_the_composite():
    from jaxpole.rl.evaluation import SETTINGS, controller_for, realism_for
    from jaxpole.rl.policy import load_policy

    comp = load_policy()
    assert "paper_ekf" in SETTINGS
    filtered = controller_for("paper_ekf", comp)
    assert filtered.name == "ddpg_composite + EKF" and filtered.period == 0.01
    np.testing.assert_allclose(realism_for("paper_ekf").noise_std, 0.1, rtol=1e-6)
    for setting in ("none", "lab", "paper"):
        assert controller_for(setting, comp) is comp
    with pytest.raises(ValueError, match="sensing setting"):
        controller_for("ekf", comp)
    from jaxpole.plant import paper_sensor_noise

    loaded = load_policy(sensors=paper_sensor_noise())
    assert loaded.name == filtered.name and loaded.period == filtered.period
    for a, b in zip(jax.tree_util.tree_leaves(loaded.data),
                    jax.tree_util.tree_leaves(filtered.data), strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(TypeError, match="Realism"):
        load_policy(sensors=0.01)
