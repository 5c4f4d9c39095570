"""Exploration noise (`jaxpole.rl.noise`): Table 2's epsilon schedule, the OU
process's stationary std, the per-environment ladder, resets at episode ends."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpole.rl import noise


def test_epsilon_schedule_table2():
    assert float(noise.epsilon(0)) == pytest.approx(1.0)
    assert float(noise.epsilon(100)) == pytest.approx(0.995**100)
    assert float(noise.epsilon(10_000)) == pytest.approx(0.01)
    s = noise.env_scales(8, True)
    assert float(s[0]) == pytest.approx(1.0) and float(s[-1]) == pytest.approx(0.1)
    np.testing.assert_array_equal(noise.env_scales(8, False), np.ones(8))


def test_ou_noise_stationary_std_and_reset():
    ou = noise.ou_noise(20000)

    def body(s, k):
        _, s = ou.sample(k, s, 0.3)
        return s, None

    state, _ = jax.lax.scan(body, ou.init(), jax.random.split(jax.random.key(0), 200))
    expected = 0.3 / np.sqrt(2 * 0.15 - 0.15**2)
    assert float(jnp.std(state)) == pytest.approx(expected, rel=0.03)
    done = jnp.arange(20000) % 2 == 0
    after = ou.reset(state, done)
    np.testing.assert_array_equal(after[::2], 0.0)
    np.testing.assert_array_equal(after[1::2], state[1::2])


def test_gaussian_noise_is_white_with_sigma():
    g = noise.gaussian_noise(20000)
    n1, s = g.sample(jax.random.key(0), g.init(), 0.3)
    n2, _ = g.sample(jax.random.key(1), s, 0.3)
    assert float(jnp.std(n1)) == pytest.approx(0.3, rel=0.03)
    assert abs(float(jnp.corrcoef(n1, n2)[0, 1])) < 0.05
