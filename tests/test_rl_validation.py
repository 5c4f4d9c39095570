"""Greedy validation (`jaxpole.rl.validation`) against the public evaluation of the
same controller on the same episodes."""

import os

import jax
import numpy as np
import pytest

from jaxpole.evaluate import evaluate
from jaxpole.rl.config import TrainConfig
from jaxpole.rl.policy import SHIPPED, controller_from_files, load_actor_checked
from jaxpole.rl.validation import make_validation, validation_set


@pytest.mark.parametrize("task", ["swingup", "balance"])
def test_validation_score_equals_jaxpole_evaluate(task):
    # the balancer alone, and the swing-up agent with the balancer handed over to
    # (the composite, `load_policy()`)
    from jaxpole.rl.envs import load_balancer
    from jaxpole.rl.policy import load_policy

    balance = os.path.join(SHIPPED, "balance")
    params, meta, _ = load_actor_checked(os.path.join(SHIPPED, task))
    cfg = TrainConfig.from_dict(dict(
        task=task, hidden=meta["hidden"], layer_norm=meta["layer_norm"],
        env=dict(obs_history=meta["obs_history"])))
    score = make_validation(cfg, plants=12, balancer=load_balancer(balance)
                            if task == "swingup" else None)
    plants, states0, _ = validation_set(task, 12)
    duration = 20.0 if task == "swingup" else 10.0
    ctrl = load_policy() if task == "swingup" else controller_from_files(balance)
    m = evaluate(ctrl, plants, jax.random.key(0), states0=states0, duration=duration)
    expected = float(np.mean(np.asarray(m.success)))
    assert float(jax.jit(score)(params)) == pytest.approx(expected, abs=1e-6)
    assert 0.0 < expected  # the check is not vacuous


def test_bad_validation_settings_are_refused():
    with pytest.raises(ValueError, match="sensing must be one of"):
        make_validation(TrainConfig(), sensing="paper")
    with pytest.raises(ValueError, match="plants must be an int >= 1"):
        make_validation(TrainConfig(), plants=0)


def test_the_validation_set_is_fixed_by_its_own_seed():
    a, b, c = (validation_set("swingup", 4), validation_set("swingup", 4),
               validation_set("swingup", 4, seed=7))
    assert np.array_equal(a[0].cart_mass, b[0].cart_mass)
    assert not np.array_equal(a[0].cart_mass, c[0].cart_mass)


def test_the_balancer_of_the_moment_comes_from_the_runs_env_params():
    # a swing-up run behind a balancer still training (`train_pair`): the score
    # with env_params holding weights W equals the score behind W's export, and an
    # untrained balancer's weights change it
    from jaxpole.env.wrappers import HandoverParams
    from jaxpole.rl.envs import load_balancer
    from jaxpole.rl.networks import Actor

    balance = os.path.join(SHIPPED, "balance")
    su, meta, _ = load_actor_checked(os.path.join(SHIPPED, "swingup"))
    bal, bmeta, _ = load_actor_checked(balance)
    cfg = TrainConfig.from_dict(dict(
        task="swingup", hidden=meta["hidden"], layer_norm=meta["layer_norm"],
        env=dict(obs_history=meta["obs_history"])))
    from_files = jax.jit(make_validation(cfg, plants=12,
                                         balancer=load_balancer(balance)))
    untrained = Actor(hidden=tuple(bmeta["hidden"]), layer_norm=bmeta["layer_norm"],
                      obs_scale=tuple(bmeta["obs_scale"])).init(
        jax.random.key(1), np.zeros(5, np.float32))
    live = load_balancer(balance).replace(weights=untrained)
    score = jax.jit(make_validation(cfg, plants=12, balancer=live))
    trained = float(from_files(su))
    assert float(score(su, HandoverParams(env=None, weights=bal))) == trained
    assert float(score(su)) < trained  # the untrained balancer it was built with
    assert trained > 0.5
