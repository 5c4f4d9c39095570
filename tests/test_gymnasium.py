"""The Gymnasium face `jaxpole.env.gymnasium`: ``check_env`` with no warnings,
seeding, NumPy in and out, the picture, the vector env equal to the jitted core
batch, bad actions."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from jaxpole import env as E  # noqa: E402
from jaxpole.env import gymnasium as G  # noqa: E402


@pytest.mark.parametrize("env_id", sorted(G.IDS))
def test_check_env_passes_without_warnings(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    assert env.spec.id == env_id
    # Gymnasium's "module:id" form imports the module itself
    other = gym.make(f"jaxpole.env.gymnasium:{env_id}")
    assert isinstance(other.unwrapped, G.CartPoleEnv)


def test_seeding_numpy_types_and_truncation():
    env = G.CartPoleEnv("swingup", episode_seconds=0.1, noise_variance=0.0)
    o1, info = env.reset(seed=5)
    o2, _ = env.reset(seed=5)
    o3, _ = env.reset(seed=6)
    np.testing.assert_array_equal(o1, o2)
    assert not np.array_equal(o1, o3)
    assert isinstance(o1, np.ndarray) and o1.dtype == np.float32 and info == {}
    env.reset(seed=5)
    for _ in range(5):
        obs, r, term, trunc, info = env.step(np.array([0.5], np.float32))
        assert isinstance(r, float) and isinstance(term, bool)
        assert obs.dtype == np.float32 and obs in env.observation_space
    assert trunc and info["episode_length"] == 5
    assert info["force"] == pytest.approx(3.0)
    # exact features: the observation is the core's, on the seeded key's episode
    np.testing.assert_allclose(obs[2] ** 2 + obs[3] ** 2, 1.0, rtol=1e-6)


def test_render_draws_cart_and_pole_where_they_are():
    env = G.CartPoleEnv("balance", render_mode="rgb_array", noise_variance=0.0)
    env.reset(seed=0)
    img = env.render()
    assert img.shape == (240, 400, 3) and img.dtype == np.uint8
    blue = np.all(img == (40, 90, 200), axis=-1)
    brown = np.all(img == (150, 90, 40), axis=-1)
    assert blue.sum() > 50 and brown.sum() > 100
    # move the cart to the right end and lay the pole flat to the right
    core = env.env.core_state(env._state)
    env._state = core.replace(state=jnp.array([0.15, 0.0, np.pi / 2, 0.0]))
    img2 = env.render()
    cols_blue = np.nonzero(np.all(img2 == (40, 90, 200), axis=-1).any(axis=0))[0]
    cols_brown = np.nonzero(np.all(img2 == (150, 90, 40), axis=-1).any(axis=0))[0]
    assert cols_blue.mean() > 200 + 0.1 * 200 / 2  # right of the centre
    assert cols_brown.max() > cols_blue.max() + 50  # the pole points right
    rows_brown = np.nonzero(np.all(img2 == (150, 90, 40), axis=-1).any(axis=1))[0]
    assert np.ptp(rows_brown) < 10  # flat
    assert G.CartPoleEnv().render() is None  # no render_mode


def test_vector_env_equals_the_core_batch():
    n = 6
    venv = gym.make_vec("jaxpole/CartPoleBalance-v0", num_envs=n,
                        vectorization_mode="vector_entry_point", noise_variance=0.0,
                        episode_seconds=0.06)
    assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    obs, _ = venv.reset(seed=2)
    assert obs.shape == (n, 5) and obs.dtype == np.float32
    core = E.CartPole("balance", episode_seconds=0.06)
    p = core.default_params
    inner = venv.unwrapped if hasattr(venv, "unwrapped") else venv
    state = inner._state
    np.testing.assert_allclose(obs, E.features(state.state), rtol=1e-6)
    actions = np.linspace(-1, 1, n, dtype=np.float32)[:, None]
    for _ in range(3):
        key = inner._key
        obs, r, term, trunc, info = venv.step(actions)
        _, k = jax.random.split(key)
        want = jax.vmap(core.step, in_axes=(0, 0, 0, None))(
            jax.random.split(k, n), state, jnp.asarray(actions[:, 0] * 6.0), p)
        np.testing.assert_allclose(obs, want[0], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(r, want[2], rtol=1e-5)
        np.testing.assert_array_equal(term, want[3])
        np.testing.assert_array_equal(info["_final_obs"], want[3] | want[4])
        np.testing.assert_allclose(info["final_obs"], want[5]["final_obs"],
                                   rtol=1e-5, atol=1e-6)
        state = want[1]
    assert np.all(term | trunc)  # 3-step episodes


def test_bad_actions_and_settings():
    env = G.CartPoleEnv(noise_variance=0.0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(1, np.float32))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must have shape"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(TypeError, match="action must be a real"):
        env.step(np.array(["left"]))
    obs, r, term, trunc, info = env.step(np.array([np.nan], np.float32))
    assert term and info["nonfinite"] and np.all(np.isfinite(obs))
    with pytest.raises(ValueError, match="render_mode"):
        G.CartPoleEnv(render_mode="human")
    with pytest.raises(ValueError, match="num_envs"):
        G.CartPoleVectorEnv(num_envs=0)


@pytest.mark.parametrize("ending", ["terminated", "truncated"])
def test_stepping_after_the_episode_ended_warns_once_as_gymnasium_does(ending):
    # Gymnasium's CartPole warns through gymnasium.logger.warn on the first step
    # after terminated = True; any further step is undefined behaviour
    env = G.CartPoleEnv("balance", episode_seconds=0.06, noise_variance=0.0)
    env.reset(seed=0)
    if ending == "terminated":  # a NaN action ends the episode (info["nonfinite"])
        out = env.step(np.array([np.nan], np.float32))
    else:
        for _ in range(3):
            out = env.step(np.zeros(1, np.float32))
    assert out[2 if ending == "terminated" else 3]
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        env.step(np.zeros(1, np.float32))
        env.step(np.zeros(1, np.float32))
    msgs = [str(w.message) for w in seen]
    assert len(msgs) == 1, msgs
    assert f"already returned {ending} = True" in msgs[0] and "reset()" in msgs[0]
    # a new episode steps without a word
    env.reset(seed=1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env.step(np.zeros(1, np.float32))
