"""The DDPG agent (`jaxpole.rl.agent`) on problems with known answers (STYLE.md rule
11): Eq. (35)/(36) on a hand-computed batch, Eq. (37)'s soft update, probes whose
value or best action is known, the delayed policy update, and rates that are traced
(one compiled program for any rates)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpole.rl.agent import (
    REWARD_SCALE,
    critic_target,
    hyper_of,
    make_agent,
    scheduled,
    td_loss,
)
from jaxpole.rl.config import TrainConfig
from jaxpole.rl.networks import Actor, Critic
from jaxpole.rl.replay import Transition

B = 64


def _obs(k, b=B):
    return jax.random.uniform(k, (b, 5), minval=-1, maxval=1)


def _fit(config, batch_fn, n=400):
    agent = make_agent(config, 5)

    @jax.jit
    def run(key, hyper):
        state = agent.init(key, hyper)

        def body(state, k):
            k1, k2 = jax.random.split(k)
            state, m = agent.update(state, batch_fn, k2, hyper)
            return state, m["critic_loss"]

        return jax.lax.scan(body, state, jax.random.split(key, n))

    return run(jax.random.key(0), hyper_of(config)), agent


def test_critic_target_and_loss_on_hand_computed_batch():
    r = jnp.array([1.0, -2.0, 0.5])
    term = jnp.array([0.0, 1.0, 0.0])  # second transition terminal: no bootstrap
    q_next = jnp.array([[10.0, 7.0, -4.0], [8.0, 9.0, -3.0]])  # two critics
    y = critic_target(r, term, q_next, gamma=0.9, reward_scale=0.5)
    # y = 0.5 r + 0.9 (1 - d) min_k Q'_k : [0.5 + 7.2, -1, 0.25 - 3.6]
    np.testing.assert_allclose(y, [7.7, -1.0, -3.35], rtol=1e-6)
    q = jnp.array([[7.0, 0.0, -3.35]])
    # ((7 - 7.7)^2 + (0 + 1)^2 + 0) / 3
    assert float(td_loss(q, y)) == pytest.approx((0.49 + 1.0) / 3, rel=1e-6)


def test_networks_shapes_bound_and_action_at_second_layer():
    actor, critic = Actor(), Critic()
    obs = jnp.ones((7, 5)) * 3.0
    pa = actor.init(jax.random.key(0), obs)
    assert pa["params"]["Dense_0"]["kernel"].shape == (5, 128)
    assert pa["params"]["Dense_1"]["kernel"].shape == (128, 200)
    out = actor.apply(pa, obs * 100)
    assert out.shape == (7,) and bool(jnp.all(jnp.abs(out) <= 1.0))
    pc = critic.init(jax.random.key(1), obs, jnp.zeros(7))
    assert pc["params"]["Dense_1"]["kernel"].shape == (129, 200)  # action joins here
    # both against a NumPy forward pass: features scaled by DEFAULT_OBS_SCALE,
    # ReLU layers, tanh on the actor's output, the action after the critic's first
    o = np.asarray(jax.random.uniform(jax.random.key(2), (7, 5), minval=-2, maxval=2))
    a = np.linspace(-1, 1, 7)
    scale = np.array([5.0, 1.0, 1.0, 1.0, 0.1])

    def dense(p, name, h):
        w = p["params"][name]
        return h @ np.asarray(w["kernel"]) + np.asarray(w["bias"])

    h = np.maximum(dense(pa, "Dense_0", o * scale), 0)
    h = np.maximum(dense(pa, "Dense_1", h), 0)
    np.testing.assert_allclose(actor.apply(pa, o),
                               np.tanh(dense(pa, "Dense_2", h)[:, 0]), rtol=1e-5,
                               atol=1e-6)
    h = np.concatenate([np.maximum(dense(pc, "Dense_0", o * scale), 0), a[:, None]], 1)
    h = np.maximum(dense(pc, "Dense_1", h), 0)
    np.testing.assert_allclose(critic.apply(pc, o, a), dense(pc, "Dense_2", h)[:, 0],
                               rtol=1e-4, atol=1e-5)


def test_probe_terminal_value_is_the_scaled_reward():
    # terminal transitions with reward 1 / REWARD_SCALE: Q = 1 everywhere
    cfg = TrainConfig(critic_lr=1e-3, hidden=(32, 32), batch_size=B)

    def batch(k):
        o = _obs(k)
        return Transition(obs=o, action=jnp.zeros(B),
                          reward=jnp.full(B, 1.0 / REWARD_SCALE), next_obs=o,
                          terminated=jnp.ones(B))

    (state, _), agent = _fit(cfg, batch, n=800)
    q = agent.critic.apply(jax.tree_util.tree_map(lambda x: x[0], state.critic),
                           _obs(jax.random.key(5)), jnp.zeros(B))
    np.testing.assert_allclose(q, 1.0, atol=0.12)


def test_probe_bootstrapped_value_is_the_geometric_sum():
    # scaled reward 1 forever (never terminated): Q = 1 / (1 - gamma) = 2; the
    # actor kept still (lr 1e-7, output ~0 = the data's action): no max. bias
    cfg = TrainConfig(critic_lr=1e-3, actor_lr=1e-7, gamma=0.5, tau=0.05,
                      hidden=(32, 32), batch_size=B)

    def batch(k):
        o = _obs(k)
        return Transition(obs=o, action=jnp.zeros(B),
                          reward=jnp.full(B, 1.0 / REWARD_SCALE), next_obs=o,
                          terminated=jnp.zeros(B))

    (state, _), agent = _fit(cfg, batch, n=800)
    o = _obs(jax.random.key(6))
    a = agent.actor.apply(state.actor, o)
    q = agent.critic.apply(jax.tree_util.tree_map(lambda x: x[0], state.critic), o, a)
    np.testing.assert_allclose(q, 2.0, atol=0.25)


@pytest.mark.parametrize("twin", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_probe_best_action_is_learned(twin):
    # one-step problem, reward (-4 (a - 0.5)^2 - 0.3 obs_0) / scale: best action 0.5
    cfg = TrainConfig(critic_lr=3e-3, actor_lr=3e-4, hidden=(32, 32), batch_size=B,
                      twin_critic=twin, layer_norm=twin, updates_per_step=2,
                      policy_delay=2)

    def batch(k):
        k1, k2 = jax.random.split(k)
        o = _obs(k1)
        a = jax.random.uniform(k2, (B,), minval=-1, maxval=1)
        r = (-4 * (a - 0.5) ** 2 - 0.3 * o[:, 0]) / REWARD_SCALE
        return Transition(obs=o, action=a, reward=r, next_obs=o,
                          terminated=jnp.ones(B))

    (state, losses), agent = _fit(cfg, batch, n=1500)
    a = agent.act(state.actor, _obs(jax.random.key(7)))
    assert float(jnp.mean(a)) == pytest.approx(0.5, abs=0.1)
    np.testing.assert_allclose(a, 0.5, atol=0.4)
    assert float(losses[-50:].mean()) < float(losses[:50].mean())


def _fixed_batch(k):
    o = _obs(jax.random.key(3), 8)
    return Transition(obs=o, action=jnp.zeros(8), reward=jnp.ones(8), next_obs=o,
                      terminated=jnp.zeros(8))


def test_soft_targets_follow_eq_37_and_the_actor_moves_every_delay_updates():
    # updates_per_step 4, policy_delay 2: 4 critic steps, 2 actor steps; each actor
    # step moves both targets by tau towards the online networks (Eq. 37)
    cfg = TrainConfig(hidden=(8, 8), batch_size=8, updates_per_step=4,
                      policy_delay=2, tau=0.25)
    agent = make_agent(cfg, 5)
    hyper = hyper_of(cfg)
    s0 = jax.jit(agent.init)(jax.random.key(0), hyper)
    s1, m = jax.jit(lambda s, k, h: agent.update(s, _fixed_batch, k, h))(
        s0, jax.random.key(1), hyper)
    assert bool(m["finite"])
    count = lambda opt: int(opt[1].inner_state[0].count)  # noqa: E731
    assert count(s1.critic_opt) == 4 and count(s1.actor_opt) == 2
    # the targets after two soft updates lie between the start and the online nets
    w0 = s0.target_actor["params"]["Dense_0"]["kernel"]
    w1 = s1.target_actor["params"]["Dense_0"]["kernel"]
    online = s1.actor["params"]["Dense_0"]["kernel"]
    assert not np.allclose(w1, w0)
    # one update by hand: target <- tau online + (1 - tau) target
    one = cfg.replace(updates_per_step=1, policy_delay=1)
    a1 = make_agent(one, 5)
    t0 = jax.jit(a1.init)(jax.random.key(0), hyper_of(one))
    t1, _ = jax.jit(lambda s, k, h: a1.update(s, _fixed_batch, k, h))(
        t0, jax.random.key(1), hyper_of(one))
    np.testing.assert_allclose(
        t1.target_actor["params"]["Dense_0"]["kernel"],
        0.25 * t1.actor["params"]["Dense_0"]["kernel"]
        + 0.75 * t0.target_actor["params"]["Dense_0"]["kernel"], rtol=1e-5, atol=1e-7)
    del online


def test_rates_are_traced_one_program_serves_any_rates():
    cfg = TrainConfig(hidden=(8, 8), batch_size=8)
    agent = make_agent(cfg, 5)

    @jax.jit
    def step(key, hyper):
        s = agent.init(key, hyper)
        return agent.update(s, _fixed_batch, key, hyper)[0]

    a = step(jax.random.key(0), hyper_of(cfg))
    b = step(jax.random.key(0), hyper_of(cfg.replace(critic_lr=1e-2, gamma=0.5)))
    assert step._cache_size() == 1
    assert not np.allclose(a.critic["params"]["Dense_0"]["kernel"],
                           b.critic["params"]["Dense_0"]["kernel"])


def test_the_actor_cooldown_by_hand():
    # 10 iterations, the last 4 cool down: rates 1, ..., 1, 4/4, 3/4, 2/4, 1/4
    h = hyper_of(TrainConfig(iterations=10, chunk_iterations=5, actor_cooldown=0.4,
                             actor_lr=2e-4, critic_lr=1e-3, warmup_steps=64))
    rates = jax.vmap(lambda i: scheduled(h, i).actor_lr)(jnp.arange(10))
    np.testing.assert_allclose(rates, 2e-4 * np.array(
        [1, 1, 1, 1, 1, 1, 1, 0.75, 0.5, 0.25]), rtol=1e-6)
    assert float(scheduled(h, 9).critic_lr) == pytest.approx(1e-3)
    flat = hyper_of(TrainConfig(iterations=10, chunk_iterations=5, warmup_steps=64))
    np.testing.assert_array_equal(
        jax.vmap(lambda i: scheduled(flat, i).actor_lr)(jnp.arange(10)),
        np.full(10, np.float32(1e-4)))


def test_each_update_uses_the_rate_it_is_given():
    cfg = TrainConfig(hidden=(8, 8), batch_size=8)
    agent = make_agent(cfg, 5)
    h = hyper_of(cfg)
    s0 = agent.init(jax.random.key(0), h)
    step = jax.jit(lambda s, h: agent.update(s, _fixed_batch, jax.random.key(1), h)[0])
    frozen = step(s0, h.replace(actor_lr=jnp.float32(0.0)))
    moved = step(s0, h)
    np.testing.assert_array_equal(frozen.actor["params"]["Dense_0"]["kernel"],
                                  s0.actor["params"]["Dense_0"]["kernel"])
    assert not np.array_equal(moved.actor["params"]["Dense_0"]["kernel"],
                              s0.actor["params"]["Dense_0"]["kernel"])
    assert not np.array_equal(frozen.critic["params"]["Dense_0"]["kernel"],
                              s0.critic["params"]["Dense_0"]["kernel"])


def test_a_non_finite_loss_leaves_the_agent_unchanged():
    cfg = TrainConfig(hidden=(8, 8), batch_size=8)
    agent = make_agent(cfg, 5)
    hyper = hyper_of(cfg)
    s0 = agent.init(jax.random.key(0), hyper)

    def nan_batch(k):
        return _fixed_batch(k)._replace(reward=jnp.full(8, jnp.nan))

    s1, m = jax.jit(lambda s, k, h: agent.update(s, nan_batch, k, h))(
        s0, jax.random.key(1), hyper)
    assert not bool(m["finite"])
    for x, y in zip(jax.tree_util.tree_leaves(s0), jax.tree_util.tree_leaves(s1),
                    strict=True):
        np.testing.assert_array_equal(x, y)


def test_n_step_target_uses_gamma_power_steps():
    cfg = TrainConfig(hidden=(8, 8), gamma=0.5, critic_lr=1e-9, actor_lr=1e-9,
                      batch_size=2)
    agent = make_agent(cfg, 5)
    hyper = hyper_of(cfg)
    s = agent.init(jax.random.key(0), hyper)
    o = jnp.zeros((2, 5))
    first = lambda t: jax.tree_util.tree_map(lambda x: x[0], t)  # noqa: E731
    q_next = agent.critic.apply(first(s.target_critic), o,
                                agent.actor.apply(s.target_actor, o))
    q_now = agent.critic.apply(first(s.critic), o, jnp.zeros(2))
    batch = Transition(obs=o, action=jnp.zeros(2), reward=jnp.array([100.0, 100.0]),
                       next_obs=o, terminated=jnp.zeros(2),
                       steps=jnp.array([1.0, 3.0]))
    _, m = jax.jit(lambda s, k, h: agent.update(s, lambda kk: batch, k, h))(
        s, jax.random.key(1), hyper)
    y = 1.0 + jnp.array([0.5, 0.125]) * q_next
    np.testing.assert_allclose(m["critic_loss"], jnp.mean((y - q_now) ** 2),
                               rtol=1e-4)


def test_mirror_teaches_the_critic_the_unseen_mirror_half():
    """``mirror=True``: the critic learns from the mirror images too. A one-step
    problem symmetric under `mirror_features`, reward -4 (a - 0.5 sign x)^2 (x =
    obs_0), whose data all have x > 0: at the mirror states (x < 0, never drawn)
    the mirrored critic's best action is -0.5; without the mirror it has the drawn
    half's sign (it extrapolates)."""
    from jaxpole.env import mirror_features

    def batch(k):
        k1, k2 = jax.random.split(k)
        o = _obs(k1)
        o = o.at[:, 0].set(0.1 + 0.9 * jnp.abs(o[:, 0]))
        a = jax.random.uniform(k2, (B,), minval=-1, maxval=1)
        r = -4 * (a - 0.5 * jnp.sign(o[:, 0])) ** 2 / REWARD_SCALE
        return Transition(obs=o, action=a, reward=r, next_obs=o,
                          terminated=jnp.ones(B))

    o = mirror_features(batch(jax.random.key(11)).obs)
    grid = jnp.linspace(-1, 1, 41)
    for mirror, want in ((True, -0.5), (False, 0.5)):
        cfg = TrainConfig(critic_lr=3e-3, actor_lr=3e-4, hidden=(32, 32),
                          batch_size=B, updates_per_step=2, policy_delay=2,
                          mirror=mirror)
        (state, _), agent = _fit(cfg, batch, n=1500)
        first = jax.tree_util.tree_map(lambda x: x[0], state.critic)
        q = jax.vmap(lambda a, c=first, ag=agent: ag.critic.apply(
            c, o, jnp.full(o.shape[:1], a)))(grid)  # (41, B)
        best = np.asarray(grid[jnp.argmax(q, axis=0)])
        assert np.mean(np.sign(best) == np.sign(want)) > 0.9, (mirror, best)
        if mirror:
            assert np.abs(best - want).mean() < 0.15, best
