"""Exported actors as controllers (`jaxpole.rl.policy`): the controller contract, the
observation history, the composite's shared history and switch rule, and the checks
of an actor's metadata against its weights at load time (issue 19)."""

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpole.rl.checkpoint import export_policy
from jaxpole.rl.networks import Actor
from jaxpole.rl.policy import SHIPPED, load_policy


def test_policy_controller_contract_and_export(tmp_path):
    from jaxpole.env import features
    actor = Actor(hidden=(16, 16))
    metas = {}
    for task, seed in (("swingup", 0), ("balance", 1)):
        p = actor.init(jax.random.key(seed), jnp.zeros(5))
        metas[task] = p
        export_policy(str(tmp_path / task), p, dict(task=task, hidden=[16, 16],
                                                    layer_norm=False))
    ctrl = load_policy(str(tmp_path))
    assert ctrl.period == pytest.approx(0.02)
    cs = ctrl.init(jax.random.key(0))
    obs_up = jnp.array([0.01, 0.0, 0.05, 0.1])  # |theta| < 0.17: balance policy
    f, _ = ctrl.act(cs, obs_up, jax.random.key(1))
    expect = 6.0 * actor.apply(metas["balance"], features(obs_up))
    assert float(f) == pytest.approx(float(expect), rel=1e-5)
    obs_down = jnp.array([0.01, 0.0, 3.0, 0.1])
    f, _ = ctrl.act(cs, obs_down, jax.random.key(1))
    expect = 6.0 * actor.apply(metas["swingup"], features(obs_down))
    assert float(f) == pytest.approx(float(expect), rel=1e-5)
    with pytest.raises(FileNotFoundError, match="not found"):
        load_policy(str(tmp_path / "nothing"))


def test_shipped_policy_loads_and_swings_up_under_evaluate():
    from jaxpole.evaluate import NEVER_UPRIGHT, NONFINITE, RAIL_HIT, SUCCESS, evaluate
    from jaxpole.params import sample_params

    ctrl = load_policy()
    plants = sample_params(jax.random.key(0), n=4)
    m = evaluate(ctrl, plants, jax.random.key(1), duration=10.0)
    # the pair its evaluation.json describes (ideal sensing: 99.8 % of 1000 plants):
    # every pole upright within 5 s, the cart within 0.25 m of the centre, no rail
    # hit, and most of these plants held through the final HOLD_TIME
    failure = np.asarray(m.failure)
    assert not np.isin(failure, [RAIL_HIT, NEVER_UPRIGHT, NONFINITE]).any()
    assert np.all(np.asarray(m.time_to_upright) < 5.0)
    assert np.all(np.asarray(m.max_abs_x) < 0.25)
    assert np.mean(failure == SUCCESS) >= 0.75


def test_history_policy_sees_newest_first_and_composite_shares_history(tmp_path):
    from jaxpole.env import features
    from jaxpole.rl.networks import DEFAULT_OBS_SCALE, Actor
    from jaxpole.rl.policy import make_composite, make_policy_controller

    net = Actor(hidden=(8, 8), obs_scale=DEFAULT_OBS_SCALE * 2)
    p = net.init(jax.random.key(0), jnp.zeros(10))
    c = make_policy_controller(p, hidden=(8, 8), history=2)
    o1, o2 = jnp.array([0.01, 0.1, 3.0, 0.2]), jnp.array([0.02, -0.1, 2.9, 0.5])
    cs = c.init(jax.random.key(0))
    f1, cs = c.act(cs, o1, jax.random.key(1))
    f2, cs = c.act(cs, o2, jax.random.key(1))
    h1 = jnp.concatenate([features(o1), features(o1)])  # first call fills history
    h2 = jnp.concatenate([features(o2), features(o1)])
    assert float(f1) == pytest.approx(6 * float(net.apply(p, h1)), rel=1e-5)
    assert float(f2) == pytest.approx(6 * float(net.apply(p, h2)), rel=1e-5)
    comp = make_composite(c, c)
    cs = comp.init(jax.random.key(0))
    g1, cs = comp.act(cs, o1, jax.random.key(1))
    g2, cs = comp.act(cs, o2, jax.random.key(1))
    assert float(g2) == pytest.approx(float(f2), rel=1e-5)
    with pytest.raises(ValueError, match="release"):
        make_composite(c, c, release=0.1)  # below the threshold


@pytest.mark.parametrize("release,latch,expect", [
    (None, False, [False, True, False, False]),  # the paper's memoryless switch
    (0.35, False, [False, True, True, False]),   # hysteresis: hand back at 0.35
    (None, True, [False, True, True, True]),     # latched once balancing
])
def test_history_composite_switch_rule_on_a_hand_made_angle_path(release, latch,
                                                                 expect):
    # The shared-history composite follows make_switching's rule: the balancing
    # policy acts at |theta| < 0.17, and after it has acted while |theta| < release
    # (or for good with latch).
    from jaxpole.rl.networks import DEFAULT_OBS_SCALE, Actor
    from jaxpole.rl.policy import make_composite, make_policy_controller

    net = Actor(hidden=(8, 8), obs_scale=DEFAULT_OBS_SCALE * 2)
    swing = make_policy_controller(net.init(jax.random.key(0), jnp.zeros(10)),
                                   hidden=(8, 8), history=2)
    bal = make_policy_controller(net.init(jax.random.key(1), jnp.zeros(10)),
                                 hidden=(8, 8), history=2)
    comp = make_composite(swing, bal, release=release, latch=latch)
    cs = comp.init(jax.random.key(0))
    ss, bs = swing.init(jax.random.key(0)), bal.init(jax.random.key(0))
    for theta, want in zip((3.0, 0.1, 0.25, 0.5), expect, strict=True):
        obs = jnp.array([0.0, 0.0, theta, 0.0])
        f, cs = comp.act(cs, obs, jax.random.key(1))
        fs, ss = swing.act(ss, obs, jax.random.key(1))  # the same shared history
        fb, bs = bal.act(bs, obs, jax.random.key(1))
        assert bool(cs.balancing) == want
        assert float(f) == float(fb if want else fs)


def test_load_policy_passes_the_switch_options_on():
    default, hyst = load_policy(), load_policy(release=0.35)

    def release(ctrl):  # memoryless pair: SwitchingData; history pair: a dict
        data = ctrl.data
        return data["release"] if isinstance(data, dict) else data.release

    assert float(release(default)) == pytest.approx(0.17)
    assert float(release(hyst)) == pytest.approx(0.35)
    # an overshoot to 0.25 rad after balancing: memoryless hands back, hysteresis not
    obs_in, obs_out = jnp.array([0.0, 0.0, 0.1, 0.0]), jnp.array([0.0, 0.0, 0.25, 3.0])
    bal = _shipped_actor("balance")
    for ctrl, expect_balance in ((default, False), (hyst, True)):
        cs = ctrl.init(jax.random.key(0))
        _, cs = ctrl.act(cs, obs_in, jax.random.key(1))
        f, cs = ctrl.act(cs, obs_out, jax.random.key(1))
        assert bool(cs.balancing) == expect_balance
        if expect_balance:
            fb, _ = bal.act(bal.init(jax.random.key(0)), obs_out, jax.random.key(1))
            assert float(f) == float(fb)


def _shipped_actor(task):
    from jaxpole.rl.policy import controller_from_files

    return controller_from_files(os.path.join(SHIPPED, task))


def _export(tmp_path, name="balance", hidden=(8, 8), **meta):
    p = Actor(hidden=hidden).init(jax.random.key(0), jnp.zeros(5))
    prefix = str(tmp_path / name)
    export_policy(prefix, p, dict(dict(task=name, hidden=list(hidden)), **meta))
    return prefix


@pytest.mark.parametrize("field,value,match", [
    ("force_limit", -6, "force_limit = -6 is invalid"),
    ("force_limit", float("nan"), "force_limit"),
    ("period", 0, "period = 0 is invalid"),
    ("hidden", [16, 16], "do not fit the architecture"),
    ("hidden", "big", "hidden = 'big' is invalid"),
    ("obs_history", 2, "do not fit the architecture"),
    ("obs_history", 0, "obs_history = 0"),
    ("layer_norm", True, "do not fit the architecture"),
    ("obs_scale", [1, 2], "obs_scale"),
    ("action_history", True, "not supported"),
])
def test_load_checks_the_metadata_against_the_weights(tmp_path, field, value, match):
    from jaxpole.rl.policy import controller_from_files

    prefix = _export(tmp_path)
    with open(prefix + ".json") as f:
        meta = json.load(f)
    meta[field] = value
    with open(prefix + ".json", "w") as f:
        json.dump(meta, f)
    with pytest.raises(ValueError, match=match):
        controller_from_files(prefix)


def test_a_good_export_loads_and_a_missing_or_corrupt_one_is_named(tmp_path):
    from jaxpole.rl.policy import controller_from_files

    prefix = _export(tmp_path)
    assert controller_from_files(prefix).period == pytest.approx(0.02)
    with pytest.raises(FileNotFoundError, match="not found"):
        controller_from_files(str(tmp_path / "nothing"))
    with open(prefix + ".npz", "wb") as f:
        f.write(b"not a zip")
    with pytest.raises(ValueError, match="corrupt"):
        controller_from_files(prefix)


def test_the_shipped_pair_passes_its_own_checks():
    from jaxpole.rl.policy import load_actor_checked

    for task in ("swingup", "balance"):
        _, meta, _ = load_actor_checked(os.path.join(SHIPPED, task))
        assert meta["force_limit"] == 6.0
