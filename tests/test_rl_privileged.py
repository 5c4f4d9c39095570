"""The asymmetric critic (``TrainConfig.privileged_critic``): plant features
(`jaxpole.env.plant_features`), their path into the replay buffer, and a probe whose
value depends on the hidden plant, which only the privileged critic can learn."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpole.env import plant_features
from jaxpole.params import ParamRanges, nominal, sample_params, table3_ranges
from jaxpole.rl.config import TrainConfig
from jaxpole.rl.ddpg import make_ddpg
from jaxpole.rl.replay import Transition
from jaxpole.rl.train import make_train

TINY = dict(num_envs=4, iterations=20, chunk_iterations=10, buffer_size=512,
            warmup_steps=16, batch_size=8, hidden=(16, 16))


def test_plant_features_hand_values():
    ranges = table3_ranges()
    names = list(ranges.bounds)
    lo = nominal().replace(**{k: ranges.bounds[k][0] for k in names})
    hi = nominal().replace(**{k: ranges.bounds[k][1] for k in names})
    np.testing.assert_allclose(plant_features(lo, ranges), -1.0, atol=1e-6)
    np.testing.assert_allclose(plant_features(hi, ranges), 1.0, atol=1e-6)
    # a 3:1 mix of lo and hi lies at -0.5 in every feature
    mix = jax.tree_util.tree_map(lambda a, b: 0.75 * a + 0.25 * b, lo, hi)
    np.testing.assert_allclose(plant_features(mix, ranges), -0.5, atol=1e-5)
    batch = sample_params(jax.random.key(0), n=7)
    f = plant_features(batch, ranges)
    assert f.shape == (7, len(names))
    assert bool(jnp.all(jnp.abs(f) <= 1.0 + 1e-6))
    flat = ParamRanges({"cart_mass": (2.0, 2.0)})  # a fixed field gives 0, not NaN
    assert float(plant_features(nominal(), flat)[0]) == 0.0


@pytest.mark.parametrize("n_step", [1, 3])
def test_buffer_rows_carry_the_plant_of_their_env(n_step):
    # 20 iterations are shorter than an episode (500 steps), so env j keeps its plant
    # and row i * N + j of the buffer (one-step: iteration i; n-step: the window
    # starting there) holds that plant's features.
    cfg = TrainConfig(**TINY, privileged_critic=True, n_step=n_step,
                      crash_penalty="paper", init_x=(0.0, 0.0))
    tr = make_train(cfg)
    ts, _ = jax.jit(tr.train)(jax.random.key(1))
    n = cfg.num_envs
    rows = int(ts.buffer.size)
    assert rows == (cfg.iterations - n_step + 1) * n
    want = plant_features(ts.env_state.plant, tr.env_params.ranges)  # (N, F)
    got = np.asarray(ts.buffer.data.privileged[:rows]).reshape(-1, n, want.shape[-1])
    assert bool(jnp.all(ts.env_state.t == cfg.iterations))  # no episode ended
    np.testing.assert_allclose(got, np.broadcast_to(want, got.shape), atol=1e-6)
    assert not np.allclose(got[:, 0], got[:, 1])  # the envs' plants differ


def test_only_the_critic_sees_the_plant():
    key = jax.random.key(2)
    a, _ = jax.jit(make_train(TrainConfig(**TINY)).train)(key)
    assert a.buffer.data.privileged is None  # off: nothing stored
    assert a.agent.critic["params"]["Dense_0"]["kernel"].shape[-2] == 5
    c, _ = jax.jit(make_train(TrainConfig(**TINY, privileged_critic=True)).train)(key)
    assert c.agent.critic["params"]["Dense_0"]["kernel"].shape[-2] == 5 + 5
    assert c.agent.actor["params"]["Dense_0"]["kernel"].shape[-2] == 5  # obs only


def test_probe_value_that_depends_on_the_hidden_plant():
    # One-step episodes whose reward is the plant's first feature, from observations
    # that say nothing about the plant: Q = reward is learnable only with the
    # features. The privileged critic fits it (loss ~ 0); the plain critic can only
    # learn the mean (loss ~ Var(feature) = 1/3 for a uniform feature).
    def batch(k):
        ko, kf = jax.random.split(k)
        obs = jax.random.uniform(ko, (64, 5), minval=-1, maxval=1)
        feats = jax.random.uniform(kf, (64, 3), minval=-1, maxval=1)
        return Transition(obs=obs, action=jnp.zeros(64), reward=feats[:, 0],
                          next_obs=obs, terminated=jnp.ones(64), privileged=feats)

    cfg = TrainConfig(critic_lr=1e-3, reward_scale=1.0, hidden=(32, 32),
                      batch_size=64)
    losses = {}
    for size in (0, 3):
        init, update, _ = make_ddpg(cfg, privileged_size=size)

        def body(agent, k, update=update, size=size):
            k1, k2 = jax.random.split(k)
            b = batch(k1)
            b = b if size else b._replace(privileged=None)
            agent, m = update(agent, b, k2)
            return agent, m["critic_loss"]

        _, loss = jax.jit(lambda key, init=init, body=body: jax.lax.scan(
            body, init(key), jax.random.split(key, 1500)))(jax.random.key(0))
        losses[size] = float(jnp.mean(loss[-200:]))
    assert losses[3] < 0.02
    assert losses[0] == pytest.approx(1.0 / 3.0, rel=0.25)


@pytest.mark.parametrize("n_step", [1, 3])
def test_privileged_state_rows_hold_the_true_state_and_the_next_one(n_step):
    # Without sensor noise the newest observation frame is the true state's
    # features: row i * N + j's privileged state (after the plant) must equal its
    # obs, and its next_privileged state its next_obs, n steps later.
    cfg = TrainConfig(**TINY, privileged_critic=True, privileged_state=True,
                      n_step=n_step, noise_variance=0.0, obs_history=2)
    tr = make_train(cfg)
    ts, _ = jax.jit(tr.train)(jax.random.key(3))
    rows = int(ts.buffer.size)
    data = jax.tree_util.tree_map(lambda x: np.asarray(x[:rows]), ts.buffer.data)
    f = len(tr.env_params.ranges.bounds)
    assert data.privileged.shape == (rows, f + 5)
    np.testing.assert_allclose(data.privileged[:, f:], data.obs[:, :5], atol=1e-6)
    np.testing.assert_allclose(data.next_privileged[:, f:], data.next_obs[:, :5],
                               atol=1e-6)
    np.testing.assert_array_equal(data.next_privileged[:, :f], data.privileged[:, :f])
    # the critic's first layer takes obs (2 frames), plant and state
    assert ts.agent.critic["params"]["Dense_0"]["kernel"].shape[-2] == 10 + f + 5
    assert ts.agent.actor["params"]["Dense_0"]["kernel"].shape[-2] == 10


def test_privileged_state_differs_from_the_observation_under_noise():
    cfg = TrainConfig(**TINY, privileged_state=True, noise_space="ekf")
    ts, _ = jax.jit(make_train(cfg).train)(jax.random.key(4))
    rows = int(ts.buffer.size)
    priv = np.asarray(ts.buffer.data.privileged[:rows])
    obs = np.asarray(ts.buffer.data.obs[:rows])
    assert priv.shape == (rows, 5)
    err = np.abs(priv - obs)[:, 0]  # x: truth against the filter's estimate
    assert 1e-4 < err.mean() < 0.05


def test_the_target_uses_next_privileged():
    cfg = TrainConfig(critic_lr=1e-3, reward_scale=1.0, hidden=(16, 16),
                      batch_size=8, privileged_state=True, gamma=0.9)
    init, update, _ = make_ddpg(cfg)
    agent = init(jax.random.key(0))
    k = jax.random.split(jax.random.key(1), 3)
    obs = jax.random.normal(k[0], (8, 5))
    priv = jax.random.normal(k[1], (8, 5))
    b = Transition(obs=obs, action=jnp.zeros(8), reward=jnp.ones(8), next_obs=obs,
                   terminated=jnp.zeros(8), privileged=priv)
    key = jax.random.key(2)
    _, same = update(agent, b, key)
    _, explicit = update(agent, b._replace(next_privileged=priv), key)
    _, other = update(agent, b._replace(next_privileged=priv + 1.0), key)
    assert float(same["critic_loss"]) == float(explicit["critic_loss"])
    assert float(other["critic_loss"]) != float(same["critic_loss"])
