"""Known-answer tests of the DDPG pieces: replay ring buffer, critic target and loss on
a
hand-computed batch, soft update, noise schedule, networks, config validation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpole.rl import noise
from jaxpole.rl.config import TrainConfig, paper_config, stable_config
from jaxpole.rl.ddpg import critic_target, soft_update, td_loss
from jaxpole.rl.networks import Actor, Critic
from jaxpole.rl.replay import Transition, make_replay


def _tr(values):
    v = jnp.asarray(values, jnp.float32)
    n = v.shape[0]
    return Transition(
        obs=jnp.tile(v[:, None], (1, 5)),
        action=v,
        reward=v,
        next_obs=jnp.zeros((n, 5)),
        terminated=jnp.zeros(n),
    )


def test_replay_wraps_around_and_keeps_newest():
    init, add, sample = make_replay(5)
    buf = init(jax.tree_util.tree_map(lambda x: x[0], _tr([0.0])))
    buf = add(buf, _tr([1, 2, 3]))
    assert int(buf.size) == 3 and int(buf.ptr) == 3
    buf = add(buf, _tr([4, 5, 6, 7]))  # writes 4, 5 at 3, 4; 6, 7 wrap to 0, 1
    assert int(buf.size) == 5 and int(buf.ptr) == 2
    np.testing.assert_array_equal(buf.data.reward, [6, 7, 3, 4, 5])
    np.testing.assert_array_equal(buf.data.obs[:, 0], [6, 7, 3, 4, 5])
    s = sample(buf, jax.random.key(0), 1000)
    assert set(np.unique(s.reward).tolist()) == {3.0, 4.0, 5.0, 6.0, 7.0}
    np.testing.assert_array_equal(s.obs[:, 0], s.reward)  # fields stay aligned
    # only the filled part is sampled
    buf2 = add(init(jax.tree_util.tree_map(lambda x: x[0], _tr([0.0]))), _tr([9, 8]))
    assert set(np.unique(sample(buf2, jax.random.key(1), 200).reward).tolist()) == {
        8,
        9,
    }
    with pytest.raises(ValueError, match="capacity"):
        make_replay(0)


def test_replay_add_is_jittable_without_retrace():
    init, add, _ = make_replay(4)
    buf = init(jax.tree_util.tree_map(lambda x: x[0], _tr([0.0])))
    add_j = jax.jit(add)
    for i in range(6):
        buf = add_j(buf, _tr([i, i]))
    assert add_j._cache_size() == 1
    np.testing.assert_array_equal(buf.data.reward, [4, 4, 5, 5])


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


def test_soft_update_arithmetic():
    target = {"w": jnp.array([1.0, 2.0]), "b": jnp.array(0.0)}
    online = {"w": jnp.array([3.0, -2.0]), "b": jnp.array(10.0)}
    out = soft_update(target, online, 0.25)
    np.testing.assert_allclose(out["w"], [1.5, 1.0])
    np.testing.assert_allclose(out["b"], 2.5)
    np.testing.assert_allclose(soft_update(target, online, 1.0)["w"], online["w"])


def test_epsilon_schedule_table2():
    assert float(noise.epsilon(0, 1.0, 0.01, 0.005)) == pytest.approx(1.0)
    assert float(noise.epsilon(100, 1.0, 0.01, 0.005)) == pytest.approx(0.995**100)
    assert float(noise.epsilon(10_000, 1.0, 0.01, 0.005)) == pytest.approx(0.01)
    s = noise.env_scales(8, True)
    assert float(s[0]) == pytest.approx(1.0) and float(s[-1]) == pytest.approx(0.1)
    np.testing.assert_array_equal(noise.env_scales(8, False), np.ones(8))


def test_ou_noise_stationary_std():
    state = jnp.zeros(20000)
    keys = jax.random.split(jax.random.key(0), 200)

    def body(s, k):
        u, s = noise.next_noise("ou", k, s, 0.3, 0.15)
        return s, None

    state, _ = jax.lax.scan(body, state, keys)
    expected = 0.3 / np.sqrt(2 * 0.15 - 0.15**2)
    assert float(jnp.std(state)) == pytest.approx(expected, rel=0.03)


def test_networks_shapes_bound_and_action_at_second_layer():
    actor, critic = Actor(), Critic()
    obs = jnp.ones((7, 5)) * 3.0
    pa = actor.init(jax.random.key(0), obs)
    assert pa["params"]["Dense_0"]["kernel"].shape == (5, 128)
    assert pa["params"]["Dense_1"]["kernel"].shape == (128, 200)
    out = actor.apply(pa, obs * 100)
    assert out.shape == (7,) and bool(jnp.all(jnp.abs(out) <= 1.0))
    pc = critic.init(jax.random.key(1), obs, jnp.zeros(7))
    assert pc["params"]["Dense_0"]["kernel"].shape == (5, 128)
    assert pc["params"]["Dense_1"]["kernel"].shape == (129, 200)  # action joins here
    assert critic.apply(pc, obs, jnp.zeros(7)).shape == (7,)


@pytest.mark.parametrize(
    "field,value,match",
    [
        ("num_envs", 0, "num_envs = 0 is invalid: must be a positive int"),
        ("batch_size", -1, "batch_size = -1 is invalid"),
        ("gamma", 1.5, r"gamma = 1.5 is invalid: must lie in \[0, 1\]"),
        ("tau", 0.0, r"tau = 0.0 is invalid: must lie in \(0, 1\]"),
        ("tau", 1.5, r"tau = 1.5 is invalid"),
        ("batch_size", 2000, "batch_size = 2000 is larger than buffer_size = 1000"),
        ("noise", "pink", "noise = 'pink' is invalid: must be one of"),
        ("actor_lr", float("nan"), "actor_lr = nan is invalid"),
        ("lr_decay", (10, 5), r"lr_decay = \(10, 5\) is invalid: must be None or"),
        ("lr_decay", (0.5, 5), "lr_decay"),
        ("lr_final_fraction", 0.0, r"lr_final_fraction = 0.0 is invalid"),
    ],
)
def test_config_validation_messages(field, value, match):
    kw = {"buffer_size": 1000, "num_envs": 8, field: value}
    with pytest.raises(ValueError, match=match):
        TrainConfig(**kw)


def test_config_rejected_before_any_compilation(monkeypatch):
    from jaxpole.rl import train as trainlib

    def boom(*a, **k):
        raise AssertionError("traced before validation")

    monkeypatch.setattr(trainlib, "make_ddpg", boom)
    with pytest.raises(ValueError, match="gamma"):
        trainlib.make_train(TrainConfig(gamma=-0.1))


def test_presets_and_round_trip():
    c = stable_config("balance", num_envs=16)
    assert c.twin_critic and c.layer_norm and c.crash_penalty == "remaining"
    p = paper_config()
    assert (p.buffer_size, p.batch_size, p.gamma, p.tau) == (1_000_000, 128, 0.95, 1e-3)
    assert (p.eps_start, p.eps_end, p.eps_decay) == (1.0, 0.01, 0.005)
    assert TrainConfig.from_dict(c.to_dict()) == c
    with pytest.raises(ValueError, match="unknown TrainConfig field"):
        TrainConfig.from_dict({"gama": 0.9})


def test_public_api_of_jaxpole_rl():
    import jaxpole.rl as rl

    assert set(rl.__all__) >= {"load_policy", "make_train", "TrainConfig",
                               "paper_config", "stable_config", "make_replay",
                               "train_pair", "pair_configs", "evaluate_pair",
                               "swingup_candidates"}
    for name in rl.__all__:
        assert hasattr(rl, name), name
    ctrl = rl.load_policy()
    assert ctrl.period == pytest.approx(0.02)


def test_lr_decay_schedule_hand_values_and_exact_adam_scaling():
    from jaxpole.rl.ddpg import lr_multiplier, make_ddpg

    cfg = TrainConfig(num_envs=4, buffer_size=64, batch_size=4, hidden=(8, 8),
                      lr_decay=(100, 300), lr_final_fraction=0.2)
    got = [float(lr_multiplier(cfg, jnp.int32(i))) for i in (0, 100, 200, 300, 900)]
    np.testing.assert_allclose(got, [1.0, 1.0, 0.6, 0.2, 0.2], rtol=1e-6)
    assert float(lr_multiplier(cfg.replace(lr_decay=None), jnp.int32(500))) == 1.0
    init, update, _ = make_ddpg(cfg)
    agent = init(jax.random.key(0))
    batch = _tr([0.1, -0.2, 0.3, 0.4])
    full, _ = update(agent, batch, jax.random.key(1), True, 1.0)
    half, _ = update(agent, batch, jax.random.key(1), True, 0.5)
    for new_full, new_half, old in (
        (full.actor, half.actor, agent.actor),
        (full.critic, half.critic, agent.critic),
    ):
        d_full = jax.tree_util.tree_map(lambda a, b: a - b, new_full, old)
        d_half = jax.tree_util.tree_map(lambda a, b: a - b, new_half, old)
        for x, y in zip(jax.tree_util.tree_leaves(d_full),
                        jax.tree_util.tree_leaves(d_half), strict=True):
            np.testing.assert_allclose(np.asarray(y), 0.5 * np.asarray(x),
                                       rtol=1e-3, atol=1e-7)  # float32 cancellation
    # the critic's Adam moments come from the same gradient whatever the scale (the
    # actor's see the critic after its scaled step, hence the tolerance above)
    for x, y in zip(jax.tree_util.tree_leaves(full.critic_opt),
                    jax.tree_util.tree_leaves(half.critic_opt), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
