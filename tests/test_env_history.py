"""The one observation-history rule (`jaxpole.env.history`: `ObservationHistory` in
training, `jaxpole.rl.policy` in closed loop) against NumPy concatenations;
`ObservationHistory` itself: test_env_wrappers.py."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxpole.env.history import fresh, push, view


def test_push_fresh_and_view_by_hand():
    a, b, c = (np.full(5, v) for v in (1.0, 2.0, 3.0))
    h = fresh(jnp.asarray(a), 3)
    np.testing.assert_array_equal(h, np.concatenate([a, a, a]))
    h = push(h, jnp.asarray(b), False, 3)
    h = push(h, jnp.asarray(c), False, 3)
    np.testing.assert_array_equal(h, np.concatenate([c, b, a]))
    np.testing.assert_array_equal(view(h, 3, 2), np.concatenate([c, b]))
    # a batch: the fresh rows restart, the others shift
    hb = push(jnp.stack([h, h]), jnp.stack([a, a]), jnp.array([True, False]), 3)
    np.testing.assert_array_equal(hb[0], np.concatenate([a, a, a]))
    np.testing.assert_array_equal(hb[1], np.concatenate([a, c, b]))
    np.testing.assert_array_equal(push(jnp.asarray(b), jnp.asarray(a), False, 1), a)
    with pytest.raises(ValueError, match="cannot run on a history of 2"):
        view(h, 2, 3)

