"""DDPG on problems with known answers (STYLE.md rule 11), determinism, vmap over
seeds, non-finite detection, and the shipped/exported policy as a Controller."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpole.rl.config import TrainConfig
from jaxpole.rl.ddpg import make_ddpg
from jaxpole.rl.replay import Transition
from jaxpole.rl.train import check_finite, make_train

TINY = dict(num_envs=4, iterations=20, chunk_iterations=10, buffer_size=512,
            warmup_steps=16, batch_size=8, hidden=(16, 16))


def _fit(config, batch_fn, n=400):
    init, update, act = make_ddpg(config)

    @jax.jit
    def run(key):
        agent = init(key)

        def body(agent, k):
            k1, k2 = jax.random.split(k)
            agent, m = update(agent, batch_fn(k1), k2)
            return agent, m["critic_loss"]

        return jax.lax.scan(body, agent, jax.random.split(key, n))

    return run(jax.random.key(0)), act


def _obs(k, b=64):
    return jax.random.uniform(k, (b, 5), minval=-1, maxval=1)


def test_probe_terminal_value_is_reward():
    cfg = TrainConfig(critic_lr=1e-3, reward_scale=1.0, hidden=(32, 32), batch_size=64)

    def batch(k):
        o = _obs(k)
        return Transition(obs=o, action=jnp.zeros(64), reward=jnp.ones(64),
                          next_obs=o, terminated=jnp.ones(64))

    (agent, _), _ = _fit(cfg, batch, n=800)
    from jaxpole.rl.networks import Critic

    q = Critic(hidden=(32, 32)).apply(jax.tree_util.tree_map(lambda x: x[0],
                                                             agent.critic),
                                      _obs(jax.random.key(5)), jnp.zeros(64))
    assert float(jnp.mean(q)) == pytest.approx(1.0, abs=0.03)
    np.testing.assert_allclose(q, 1.0, atol=0.12)


def test_probe_bootstrapped_value_is_geometric_sum():
    # reward 1 forever (self-loop, never terminated): Q = 1 / (1 - gamma) = 2
    # actor kept still (lr 1e-7, output ~0 = the data's action): no max. bias
    cfg = TrainConfig(critic_lr=1e-3, actor_lr=1e-7, reward_scale=1.0, gamma=0.5,
                      tau=0.05, hidden=(32, 32), batch_size=64)

    def batch(k):
        o = _obs(k)
        return Transition(obs=o, action=jnp.zeros(64), reward=jnp.ones(64),
                          next_obs=o, terminated=jnp.zeros(64))

    (agent, _), _ = _fit(cfg, batch, n=800)
    from jaxpole.rl.networks import Actor, Critic

    o = _obs(jax.random.key(6))
    a = Actor(hidden=(32, 32)).apply(agent.actor, o)
    q = Critic(hidden=(32, 32)).apply(jax.tree_util.tree_map(lambda x: x[0],
                                                             agent.critic), o, a)
    assert float(jnp.mean(q)) == pytest.approx(2.0, abs=0.06)
    np.testing.assert_allclose(q, 2.0, atol=0.25)


@pytest.mark.parametrize("twin", [False, True])
def test_probe_best_action_is_learned(twin):
    # one-step problem, reward -4 (a - 0.5)^2 - 0.3 obs_0: the best action is 0.5
    cfg = TrainConfig(critic_lr=3e-3, actor_lr=3e-4, reward_scale=1.0, hidden=(32, 32),
                      batch_size=64, twin_critic=twin, layer_norm=twin)

    def batch(k):
        k1, k2 = jax.random.split(k)
        o = _obs(k1)
        a = jax.random.uniform(k2, (64,), minval=-1, maxval=1)
        return Transition(obs=o, action=a, reward=-4 * (a - 0.5) ** 2 - 0.3 * o[:, 0],
                          next_obs=o, terminated=jnp.ones(64))

    (agent, losses), act = _fit(cfg, batch, n=3000)
    a = act(agent.actor, _obs(jax.random.key(7)))
    assert float(jnp.mean(a)) == pytest.approx(0.5, abs=0.1)
    np.testing.assert_allclose(a, 0.5, atol=0.2)
    assert float(losses[-50:].mean()) < float(losses[:50].mean())


def test_same_key_same_weights_and_train_equals_chunks():
    cfg = TrainConfig(**TINY)
    tr = make_train(cfg)
    ts1, m1 = jax.jit(tr.train)(jax.random.key(3))
    ts2, _ = jax.jit(tr.train)(jax.random.key(3))
    ts3, _ = jax.jit(tr.train)(jax.random.key(4))
    l1, l2, l3 = (jax.tree_util.tree_leaves(t.agent.actor) for t in (ts1, ts2, ts3))
    for a, b in zip(l1, l2, strict=True):
        np.testing.assert_array_equal(a, b)
    assert any(not np.array_equal(a, c) for a, c in zip(l1, l3, strict=True))
    assert int(ts1.iteration) == 20 and int(ts1.updates) > 0
    assert m1["episodes"].shape == (20,)
    # composing init and chunks on the host gives the same state
    chunk = jax.jit(tr.chunk)
    ts = jax.jit(tr.init)(jax.random.key(3))
    for _ in range(cfg.num_chunks):
        ts, _ = chunk(ts)
    for a, b in zip(jax.tree_util.tree_leaves(ts.agent), jax.tree_util.tree_leaves(
            ts1.agent), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


def test_vmapped_seeds_equal_separate_runs():
    cfg = TrainConfig(**TINY)
    tr = make_train(cfg)
    keys = jnp.stack([jax.random.key(0), jax.random.key(1)])
    tsb, _ = jax.jit(jax.vmap(tr.train))(keys)
    ts1, _ = jax.jit(tr.train)(keys[1])
    for a, b in zip(jax.tree_util.tree_leaves(tsb.agent.actor),
                    jax.tree_util.tree_leaves(ts1.agent.actor), strict=True):
        np.testing.assert_allclose(a[1], b, rtol=1e-4, atol=1e-5)


def test_nonfinite_loss_stops_with_the_update_named():
    cfg = TrainConfig(**TINY)
    tr = make_train(cfg)
    ts = jax.jit(tr.init)(jax.random.key(0))
    buf = ts.buffer
    data = buf.data._replace(reward=jnp.full_like(buf.data.reward, jnp.nan))
    ts = ts.replace(buffer=buf.replace(data=data, size=jnp.int32(512)))
    before = jax.tree_util.tree_leaves(ts.agent.actor)
    ts, _ = jax.jit(tr.chunk)(ts)
    assert int(ts.nonfinite_update) == 1
    with pytest.raises(FloatingPointError, match="at gradient update 1 "):
        check_finite(ts)
    for a, b in zip(before, jax.tree_util.tree_leaves(ts.agent.actor), strict=True):
        np.testing.assert_array_equal(a, b)  # last finite weights kept
    assert all(np.all(np.isfinite(x)) for x in jax.tree_util.tree_leaves(ts.agent))


def test_chunk_does_not_retrace():
    import chex

    cfg = TrainConfig(**TINY)
    tr = make_train(cfg)
    chunk = jax.jit(chex.assert_max_traces(tr.chunk, n=1))
    ts = jax.jit(tr.init)(jax.random.key(0))
    for _ in range(3):
        ts, _ = chunk(ts)
    chex.clear_trace_counter()


def test_policy_controller_contract_and_export(tmp_path):
    from jaxpole.env import features
    from jaxpole.rl.checkpoint import export_policy
    from jaxpole.rl.networks import Actor
    from jaxpole.rl.policy import load_policy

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


def test_shipped_policy_loads_and_runs_under_evaluate():
    from jaxpole.evaluate import evaluate
    from jaxpole.params import sample_params
    from jaxpole.plant import paper_sensor_noise
    from jaxpole.rl.policy import load_policy

    ctrl = load_policy()
    plants = sample_params(jax.random.key(0), n=4)
    m = evaluate(ctrl, plants, jax.random.key(1), duration=6.0,
                 realism=paper_sensor_noise())
    assert m.success.shape == (4,)
    assert np.all(np.isfinite(np.asarray(m.max_abs_x)))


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
    from jaxpole.rl.policy import load_policy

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
    import os

    from jaxpole.rl.policy import SHIPPED, controller_from_files

    return controller_from_files(os.path.join(SHIPPED, task))


def test_lr_decay_only_acts_from_its_begin_iteration():
    base = TrainConfig(**TINY)
    late = base.replace(lr_decay=(20, 40))  # begins after this 20-iteration run
    early = base.replace(lr_decay=(0, 10))
    w = {}
    for name, cfg in (("base", base), ("late", late), ("early", early)):
        ts, _ = jax.jit(make_train(cfg).train)(jax.random.key(0))
        w[name] = jax.tree_util.tree_leaves(ts.agent.actor)
    for a, b in zip(w["base"], w["late"], strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert any(not np.array_equal(a, b) for a, b in zip(w["base"], w["early"],
                                                        strict=True))


def test_obs_history_training_runs_and_buffer_shapes():
    cfg = TrainConfig(**{**TINY, "obs_history": 3})
    tr = make_train(cfg)
    ts, _ = jax.jit(tr.train)(jax.random.key(0))
    assert ts.obs.shape == (4, 15) and ts.buffer.data.next_obs.shape == (512, 15)
    # after a reset the history is the first observation repeated
    o = np.asarray(jax.jit(tr.init)(jax.random.key(0)).obs)
    np.testing.assert_array_equal(o[:, :5], o[:, 5:10])


@pytest.mark.slow
def test_end_to_end_balance_training_learns():
    """A short noise-free balance run must beat the untrained actor clearly."""
    from jaxpole.evaluate import evaluate
    from jaxpole.params import sample_params
    from jaxpole.rl.policy import make_policy_controller

    cfg = TrainConfig(task="balance", num_envs=128, iterations=2000,
                      chunk_iterations=500, updates_per_step=4, warmup_steps=5000,
                      buffer_size=200_000, batch_size=256, gamma=0.99, tau=5e-3,
                      actor_lr=3e-4, twin_critic=True, layer_norm=True,
                      noise="gaussian", per_env_noise=True, decay_every=1000,
                      noise_variance=0.0)
    tr = make_train(cfg)
    ts0 = jax.jit(tr.init)(jax.random.key(0))
    ts, _ = jax.jit(tr.train)(jax.random.key(0))
    check_finite(ts)
    plants = sample_params(jax.random.key(1), n=64)
    u = jax.random.uniform(jax.random.key(2), (64, 4), minval=-1, maxval=1)
    s0 = u * jnp.array([0.03, 0.2, 0.1, 0.5])
    rates = []
    for agent in (ts0.agent, ts.agent):
        c = make_policy_controller(agent.actor, layer_norm=True)
        m = evaluate(c, plants, jax.random.key(3), states0=s0, duration=10.0)
        rates.append(float(np.mean(m.success)))
    assert rates[0] < 0.05 and rates[1] > 0.3, rates
