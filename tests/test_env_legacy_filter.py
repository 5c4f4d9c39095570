"""Tests of jaxpole.env's ``noise_space="ekf"``: the policy observes the extended
Kalman filter's estimate, computed exactly as `jaxpole.controllers.make_filtered`
computes it in front of a controller in `jaxpole.evaluate`. (jit = eager and vmap =
loop for every noise space: `tests/test_env.py`.)"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpole.env import _legacy as env
from jaxpole.controllers.base import Controller
from jaxpole.controllers.observer import make_filtered
from jaxpole.integrate import step as integrate_step
from jaxpole.params import nominal
from jaxpole.plant import paper_sensor_noise
from jaxpole.rl.config import TrainConfig


def _constant_force(force):
    """A controller that always applies ``force`` [N], at the policy's 0.02 s."""
    return Controller(
        data=jnp.float32(force),
        init_fn=lambda data, key: jnp.zeros(()),
        act_fn=lambda data, state, obs, key: (data, state),
        period=0.02,
        name="constant",
    )


def test_estimate_equals_make_filtered_on_the_same_measurements():
    """Replay the env's own noise draws through the evaluation's filtered controller:
    the same truth (RK4 per 0.01 s sample), measurements and estimates."""
    p = env.make_env_params("swingup", noise_space="ekf", randomise=False)
    force = 2.5
    obs, st = env.reset(jax.random.key(0), p)
    k_reset_obs = jax.random.split(jax.random.key(0), 6)[5]
    y0 = st.state + p.noise_std[jnp.array([0, 1, 2, 4])] * jax.random.normal(
        k_reset_obs, (4,)
    )
    filtered = make_filtered(_constant_force(force), nominal(), paper_sensor_noise())
    fstate = filtered.init(jax.random.key(1))
    f_out, fstate = filtered.act(fstate, y0, jax.random.key(2))
    np.testing.assert_allclose(fstate.estimate, st.filter.estimate, rtol=0, atol=0)
    np.testing.assert_allclose(obs, env.features(y0), atol=1e-7)
    truth = st.state
    for i in range(5):
        key = jax.random.key(10 + i)
        obs, st, *_ = env.step(key, st, force, p)
        k_obs, _ = jax.random.split(key)
        for k in jax.random.split(k_obs, env.SENSOR_SAMPLES):
            truth = integrate_step(
                jax.tree_util.tree_map(jnp.float32, nominal()),
                truth,
                jnp.float32(force),
                0.01,
                method="rk4",
                substeps=1,
                friction="exact",
            )
            y = truth + 0.1 * jax.random.normal(k, (4,))
            f_out, fstate = filtered.act(fstate, y, jax.random.key(2))
            assert float(f_out) == force
        np.testing.assert_allclose(st.state, truth, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(st.filter.estimate, fstate.estimate, atol=1e-5)
        np.testing.assert_allclose(st.filter.covariance, fstate.covariance, atol=1e-7)
        np.testing.assert_allclose(obs, env.features(fstate.estimate), atol=1e-5)


def test_filter_brings_the_errors_well_below_the_sensor_noise():
    p = env.make_env_params("swingup", noise_space="ekf")
    reset, step = env.make_env(p)
    n, steps = 64, 100
    obs, st = reset(jax.random.split(jax.random.key(3), n))

    def body(carry, k):
        st = carry
        ka, ks = jax.random.split(k)
        force = 3.0 * jax.random.normal(ka, (n,))
        obs, st, *_ = step(jax.random.split(ks, n), st, force)
        err = st.filter.estimate - st.state
        return st, err.at[:, 2].set(jnp.angle(jnp.exp(1j * err[:, 2])))

    _, err = jax.jit(lambda s: jax.lax.scan(body, s, jax.random.split(
        jax.random.key(4), steps)))(st)
    rms = np.sqrt(np.mean(np.asarray(err[20:]) ** 2, axis=(0, 1)))
    # the measurement noise has std 0.1 on every state
    assert np.all(rms < [0.03, 0.08, 0.03, 0.1]), rms
    assert np.all(np.isfinite(np.asarray(err)))


def test_filter_start_state_starts_at_the_true_state_and_resets_with_episodes():
    p = env.make_env_params("balance", noise_space="ekf", filter_start="state",
                            episode_seconds=0.04)
    obs, st = env.reset(jax.random.key(5), p)
    np.testing.assert_array_equal(st.filter.estimate, st.state)
    np.testing.assert_allclose(st.filter.covariance, 0.01 * np.eye(4), rtol=1e-6)
    np.testing.assert_allclose(obs, env.features(st.state), atol=1e-7)
    obs, st, *_ = env.step(jax.random.key(6), st, 0.0, p)
    assert int(st.t) == 1 and not np.array_equal(st.filter.estimate, st.state)
    obs, st, _, term, trunc, info = env.step(jax.random.key(7), st, 0.0, p)
    assert bool(trunc | term) and int(st.t) == 0
    np.testing.assert_array_equal(st.filter.estimate, st.state)  # a new episode


def test_grad_flows_through_the_filtered_step():
    p = env.make_env_params("swingup", noise_space="ekf", randomise=False)
    _, st = env.reset(jax.random.key(9), p)

    def x_estimate(force):
        obs, *_ = env.step(jax.random.key(10), st, force, p)
        return obs[0]

    g = jax.grad(x_estimate)(1.0)
    e = 1e-2
    fd = (x_estimate(1.0 + e) - x_estimate(1.0 - e)) / (2 * e)
    assert float(g) == pytest.approx(float(fd), rel=2e-2)
    assert float(g) > 0  # pushing right moves the estimate right


def test_bad_filter_settings_raise_clear_errors():
    with pytest.raises(ValueError, match="variance > 0 on every measured state"):
        env.make_env_params(noise_space="ekf", noise_variance=(0.01, 0, 0.01, 0, 0.01))
    # the cos feature is not measured: a zero there is allowed
    env.make_env_params(noise_space="ekf", noise_variance=(0.01, 0.01, 0.01, 0, 0.01))
    with pytest.raises(ValueError, match="multiple of 2"):
        env.make_env_params(noise_space="ekf", substeps=3)
    with pytest.raises(ValueError, match="filter_start must be one of"):
        env.make_env_params(noise_space="ekf", filter_start="truth")
    with pytest.raises(ValueError, match="noise_variance.*measured state"):
        TrainConfig(noise_space="ekf", noise_variance=0.0)
    with pytest.raises(ValueError, match="substeps.*multiple of 2"):
        TrainConfig(noise_space="ekf", substeps=3)
    with pytest.raises(ValueError, match="filter_start"):
        TrainConfig(filter_start="truth")


def test_training_with_the_filter_is_deterministic_and_feeds_it_the_estimate():
    from jaxpole.rl.train import make_train

    cfg = TrainConfig(num_envs=4, iterations=20, chunk_iterations=10,
                      buffer_size=512, warmup_steps=16, batch_size=8,
                      hidden=(16, 16), noise_space="ekf", obs_history=2)
    train = jax.jit(make_train(cfg).train)
    ts, metrics = train(jax.random.key(0))
    ts2, _ = train(jax.random.key(0))
    for a, b in zip(jax.tree_util.tree_leaves(ts.agent),
                    jax.tree_util.tree_leaves(ts2.agent), strict=True):
        np.testing.assert_array_equal(a, b)
    # the newest frame the actor sees is the estimate's features, not the truth's
    newest = ts.obs[:, :5]
    np.testing.assert_allclose(newest, env.features(ts.env_state.filter.estimate),
                               atol=1e-6)
    assert not np.allclose(newest, env.features(ts.env_state.state), atol=1e-3)


def test_noise_fraction_leaves_the_last_envs_noise_free():
    from jaxpole.rl.train import make_train

    cfg = TrainConfig(num_envs=4, iterations=12, chunk_iterations=6,
                      buffer_size=512, warmup_steps=16, batch_size=8,
                      hidden=(16, 16), noise_space="ekf", noise_fraction=0.5)
    ts, _ = jax.jit(make_train(cfg).train)(jax.random.key(1))
    truth = np.asarray(env.features(ts.env_state.state))
    np.testing.assert_array_equal(np.asarray(ts.obs[2:]), truth[2:])
    assert np.all(np.abs(np.asarray(ts.obs[:2]) - truth[:2]).max(axis=1) > 1e-4)
    with pytest.raises(ValueError, match="noise_fraction"):
        TrainConfig(noise_fraction=0.0)
    with pytest.raises(ValueError, match="leaves none of the 32 environments"):
        TrainConfig(num_envs=32, noise_fraction=0.01)
