"""Tests of jaxpole.env: rewards (Eq. 40, 41), termination vs truncation, resets,
randomisation, noise."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpole.env import _legacy as env
from jaxpole.params import CartPoleParams


def _state(x=0.0, xd=0.0, th=0.0, thd=0.0, t=0, plant=None):
    plant = plant or jax.tree_util.tree_map(jnp.float32, CartPoleParams())
    return env.EnvState(
        state=jnp.array([x, xd, th, thd], jnp.float32),
        plant=plant,
        t=jnp.int32(t),
        ep_return=jnp.float32(0),
    )


def test_reward_eq40_eq41_hand_values():
    p = env.make_env_params("swingup")
    s = jnp.array([0.1, 0.0, 0.5, 2.0])
    r, term = env.reward_and_termination(s, 1, p)
    # -0.1 (10*0.25 + 0.01 + 0.05*4) = -0.271
    assert float(r) == pytest.approx(-0.271, abs=1e-6) and not bool(term)
    r, term = env.reward_and_termination(jnp.array([0.25, 0.0, 0.0, 0.0]), 1, p)
    assert float(r) == pytest.approx(-0.1 * 0.0625 - 1000.0, abs=1e-4) and bool(term)
    # angle is wrapped: theta = 2 pi - 0.5 costs like -0.5
    r2, _ = env.reward_and_termination(
        jnp.array([0.1, 0.0, 2 * np.pi - 0.5, 2.0]), 1, p
    )
    assert float(r2) == pytest.approx(-0.271, abs=1e-5)
    pb = env.make_env_params("balance")
    r, term = env.reward_and_termination(jnp.array([0.1, 0.0, 0.3, 2.0]), 1, pb)
    # -0.1 (5*0.09 + 0.01 + 0.2) = -0.066
    assert float(r) == pytest.approx(-0.066, abs=1e-6) and not bool(term)
    r, term = env.reward_and_termination(jnp.array([0.0, 0.0, 0.4, 0.0]), 1, pb)
    assert float(r) == pytest.approx(-0.1 * 5 * 0.16 - 200.0, abs=1e-4) and bool(term)


def test_remaining_crash_penalty_makes_crashing_no_cheaper_than_hanging():
    p = env.make_env_params("swingup", crash_penalty="remaining")
    t_next = 100
    r, term = env.reward_and_termination(jnp.array([0.25, 0.0, np.pi, 0.0]), t_next, p)
    hang = -0.1 * (10 * np.pi**2 + 0.2**2)  # worst angle and worst x per step
    expected = -0.1 * (10 * np.pi**2 + 0.0625) - 1000 + hang * (500 - t_next)
    assert bool(term) and float(r) == pytest.approx(expected, rel=1e-5)
    # paper: crashing at once (-1000) beats hanging for the whole episode (~ -4935)
    assert -1000 > hang * 500


def test_truncation_is_not_termination_and_resets():
    p = env.make_env_params("swingup", episode_seconds=0.1, noise_variance=0.0)
    st = _state(th=np.pi, t=4)
    obs, st2, r, term, trunc, info = env.step(jax.random.key(0), st, 0.0, p)
    assert bool(trunc) and not bool(term)
    assert int(st2.t) == 0  # reset
    np.testing.assert_allclose(
        info["final_obs"], env.features(info["final_state"]), atol=1e-6
    )
    assert int(info["episode_length"]) == 5
    # termination at the rail: terminated, not truncated
    st = _state(x=0.199, xd=1.0, th=np.pi, t=4)
    _, _, r, term, trunc, info = env.step(jax.random.key(0), st, 6.0, p)
    assert bool(term) and not bool(trunc) and float(r) < -999


def test_balance_terminates_at_angle_limit():
    p = env.make_env_params("balance", noise_variance=0.0)
    _, _, r, term, trunc, _ = env.step(jax.random.key(0), _state(th=0.36), 0.0, p)
    assert bool(term) and not bool(trunc) and float(r) < -199


def test_reset_ranges_and_randomisation():
    p = env.make_env_params("balance")
    keys = jax.random.split(jax.random.key(1), 2000)
    obs, st = jax.vmap(env.reset, in_axes=(0, None))(keys, p)
    s = np.asarray(st.state)
    assert np.all(np.abs(s[:, 0]) <= 0.03) and np.all(np.abs(s[:, 1]) <= 0.2)
    assert np.all(np.abs(s[:, 2]) <= 0.17) and np.all(np.abs(s[:, 3]) <= 4.0)
    assert s[:, 3].std() > 2.0  # spread over (-4, 4): std 4/sqrt(3) = 2.31
    M = np.asarray(st.plant.cart_mass)
    assert M.min() >= 0.86 - 1e-6 and M.max() <= 1.26 + 1e-6 and M.std() > 0.1
    J = np.asarray(st.plant.pole_inertia)
    np.testing.assert_allclose(
        J,
        np.asarray(st.plant.pole_mass) * np.asarray(st.plant.pole_com) ** 2 / 3,
        rtol=1e-5,
    )
    su = env.make_env_params("swingup")
    _, st = jax.vmap(env.reset, in_axes=(0, None))(keys, su)
    np.testing.assert_allclose(np.asarray(st.state)[:, 2], np.pi, rtol=1e-6)


def test_observation_noise_statistics_per_component():
    var = (0.01, 0.0, 0.04, 0.0, 0.25)
    p = env.make_env_params("swingup", noise_variance=var)
    s = jnp.array([0.05, 0.1, 0.3, -1.0])
    keys = jax.random.split(jax.random.key(2), 20000)
    obs = jax.vmap(env.observe, in_axes=(0, None, None))(keys, s, p)
    err = np.asarray(obs) - np.asarray(env.features(s))
    np.testing.assert_allclose(err.mean(0), 0, atol=0.01)
    np.testing.assert_allclose(err.var(0), var, rtol=0.05, atol=1e-9)


@pytest.mark.parametrize("noise_space", env.NOISE_SPACES)
def test_jit_equals_eager_and_vmap_equals_loop(noise_space):
    p = env.make_env_params("swingup", noise_space=noise_space)
    k = jax.random.key(3)
    o, st = env.reset(k, p)
    oj, stj = jax.jit(env.reset, static_argnums=())(k, p)
    np.testing.assert_allclose(o, oj, rtol=1e-6)
    out = env.step(k, st, 3.0, p)
    outj = jax.jit(env.step)(k, st, 3.0, p)
    np.testing.assert_allclose(out[0], outj[0], rtol=1e-5, atol=1e-6)
    keys = jax.random.split(k, 3)
    actions = jnp.array([3.0, -2.0, 0.5])
    reset_b, step_b = env.make_env(p)
    ob, sb = reset_b(keys)
    ob2, sb2, *_ = step_b(keys, sb, actions)
    for i in range(3):
        oi, si = env.reset(keys[i], p)
        np.testing.assert_allclose(ob[i], oi, rtol=1e-6)
        oi2, si2, *_ = env.step(keys[i], si, actions[i], p)
        np.testing.assert_allclose(ob2[i], oi2, rtol=1e-5, atol=1e-6)
        if si2.filter is not None:
            np.testing.assert_allclose(sb2.filter.covariance[i], si2.filter.covariance,
                                       rtol=1e-5, atol=1e-9)


def test_bad_arguments_raise_clear_errors():
    with pytest.raises(ValueError, match="task must be one of"):
        env.make_env_params("walk")
    with pytest.raises(ValueError, match="noise_variance"):
        env.make_env_params(noise_variance=-1.0)
    with pytest.raises(ValueError, match="crash_penalty"):
        env.make_env_params(crash_penalty="none")
    with pytest.raises(ValueError, match="dt must be"):
        env.make_env_params(dt=0.0)


def test_top_start_fraction_starts_that_share_near_the_top_only():
    ks = jax.random.split(jax.random.key(0), 4000)
    reset = jax.vmap(env.reset, in_axes=(0, None))
    _, s0 = reset(ks, env.make_env_params("swingup"))
    _, s1 = reset(ks, env.make_env_params("swingup", top_start_fraction=0.3))
    th0, th1 = np.asarray(s0.state[:, 2]), np.asarray(s1.state[:, 2])
    assert np.all(th0 == np.float32(np.pi))
    top = np.abs(th1) < 0.17 + 1e-6
    # binomial(4000, 0.3): std 0.0072
    assert abs(top.mean() - 0.3) < 0.03
    assert np.all(np.abs(np.asarray(s1.state[top, 3])) <= 1.0)
    # every other draw is unchanged: same plants, same x0, v0; the rest hang
    np.testing.assert_array_equal(np.asarray(s0.state[~top]),
                                  np.asarray(s1.state[~top]))
    np.testing.assert_array_equal(np.asarray(s0.state[:, :2]),
                                  np.asarray(s1.state[:, :2]))
    np.testing.assert_array_equal(np.asarray(s0.plant.cart_mass),
                                  np.asarray(s1.plant.cart_mass))
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="top_start_fraction must lie in"):
            env.make_env_params("swingup", top_start_fraction=bad)


def test_start_states_start_that_share_from_bank_rows():
    bank = np.array([[0.05, -0.3, 0.16, -2.0], [-0.08, 0.4, -0.15, 3.0],
                     [0.1, 0.0, 0.12, -1.0]], np.float32)
    ks = jax.random.split(jax.random.key(1), 4000)
    reset = jax.vmap(env.reset, in_axes=(0, None))
    _, s0 = reset(ks, env.make_env_params("balance"))
    _, s1 = reset(ks, env.make_env_params("balance", start_states=bank,
                                          start_states_fraction=0.4))
    _, s_none = reset(ks, env.make_env_params("balance", start_states=bank,
                                              start_states_fraction=0.0))
    a, b = np.asarray(s0.state), np.asarray(s1.state)
    from_bank = np.any(np.all(b[:, None, :] == bank[None], axis=-1), axis=1)
    assert abs(from_bank.mean() - 0.4) < 0.03  # binomial std 0.008
    rows = np.argmax(np.all(b[from_bank][:, None, :] == bank[None], axis=-1), axis=1)
    assert np.all(np.bincount(rows, minlength=3) > 400)  # every row is drawn
    # the other episodes, the plants, and fraction 0 are draws without the bank
    np.testing.assert_array_equal(a[~from_bank], b[~from_bank])
    np.testing.assert_array_equal(a, np.asarray(s_none.state))
    np.testing.assert_array_equal(np.asarray(s0.plant.pole_com),
                                  np.asarray(s1.plant.pole_com))
    for bad, match in ((np.zeros((3, 5)), "shape"), (np.zeros((0, 4)), "shape"),
                       (np.full((2, 4), np.nan), "non-finite")):
        with pytest.raises(ValueError, match=match):
            env.make_env_params("balance", start_states=bad)
    with pytest.raises(ValueError, match="start_states_fraction must lie in"):
        env.make_env_params("balance", start_states=bank, start_states_fraction=2.0)
