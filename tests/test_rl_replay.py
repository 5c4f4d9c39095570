"""The replay ring buffer (`jaxpole.rl.replay`): wrap-around, uniform sampling of the
filled part, aligned fields, jit without retracing."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpole.rl.replay import Transition, make_replay


def _tr(values):
    v = jnp.asarray(values, jnp.float32)
    n = v.shape[0]
    return Transition(obs=jnp.tile(v[:, None], (1, 5)), action=v, reward=v,
                      next_obs=jnp.zeros((n, 5)), terminated=jnp.zeros(n))


def _one():
    return jax.tree_util.tree_map(lambda x: x[0], _tr([0.0]))


def test_replay_wraps_around_and_keeps_newest():
    init, add, sample = make_replay(5)
    buf = add(init(_one()), _tr([1, 2, 3]))
    assert int(buf.size) == 3 and int(buf.ptr) == 3
    buf = add(buf, _tr([4, 5, 6, 7]))  # writes 4, 5 at 3, 4; 6, 7 wrap to 0, 1
    assert int(buf.size) == 5 and int(buf.ptr) == 2
    np.testing.assert_array_equal(buf.data.reward, [6, 7, 3, 4, 5])
    np.testing.assert_array_equal(buf.data.obs[:, 0], [6, 7, 3, 4, 5])
    s = sample(buf, jax.random.key(0), 1000)
    assert set(np.unique(s.reward).tolist()) == {3.0, 4.0, 5.0, 6.0, 7.0}
    np.testing.assert_array_equal(s.obs[:, 0], s.reward)  # fields stay aligned
    buf2 = add(init(_one()), _tr([9, 8]))  # only the filled part is sampled
    assert set(np.unique(sample(buf2, jax.random.key(1), 200).reward).tolist()) == {
        8, 9}
    with pytest.raises(ValueError, match="capacity"):
        make_replay(0)
    with pytest.raises(ValueError, match="cannot add 6"):
        add(init(_one()), _tr([1, 2, 3, 4, 5, 6]))


def test_replay_add_is_jittable_without_retrace():
    init, add, _ = make_replay(4)
    buf = init(_one())
    add_j = jax.jit(add)
    for i in range(6):
        buf = add_j(buf, _tr([i, i]))
    assert add_j._cache_size() == 1
    np.testing.assert_array_equal(buf.data.reward, [4, 4, 5, 5])


def test_an_invalid_add_changes_nothing_even_when_full_and_vmaps_per_seed():
    init, add, _ = make_replay(5)
    empty = init(_one())
    full = add(add(empty, _tr([1, 2, 3])), _tr([4, 5, 6, 7]))  # wrapped, ptr 2
    for buf in (empty, full):
        same = add(buf, _tr([8, 9]), False)
        for a, b in zip(jax.tree_util.tree_leaves(buf),
                        jax.tree_util.tree_leaves(same), strict=True):
            np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(add(full, _tr([8, 9]), True).data.reward,
                                  [6, 7, 8, 9, 5])
    # a batched flag under vmap (seeds at different stages) acts per seed
    two = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), full)
    both = jax.vmap(add)(two, jax.tree_util.tree_map(
        lambda x: jnp.stack([x, x]), _tr([8, 9])), jnp.array([True, False]))
    np.testing.assert_array_equal(both.data.reward, [[6, 7, 8, 9, 5],
                                                     [6, 7, 3, 4, 5]])
    np.testing.assert_array_equal(both.ptr, [4, 2])


def test_mirror_half_flips_half_the_transitions_exactly():
    """`mirror_half`: each transition is either the drawn one or its mirror image
    (obs and next_obs through `mirror_features`, -action; reward, termination,
    steps and the plant's features unchanged), about half of them mirrored; jit
    = eager; one key, one batch."""
    from jaxpole.env import mirror_features
    from jaxpole.rl.replay import mirror_half

    rng = np.random.default_rng(0)
    n = 4000
    batch = Transition(
        obs=jnp.asarray(rng.normal(size=(n, 10)), jnp.float32),
        action=jnp.asarray(rng.uniform(-1, 1, n), jnp.float32),
        reward=jnp.asarray(rng.normal(size=n), jnp.float32),
        next_obs=jnp.asarray(rng.normal(size=(n, 10)), jnp.float32),
        terminated=jnp.asarray(rng.integers(0, 2, n), jnp.float32),
        steps=jnp.full((n,), 3.0, jnp.float32),
        privileged=jnp.asarray(rng.normal(size=(n, 5)), jnp.float32))
    out = mirror_half(jax.random.key(1), batch, mirror_features)
    flipped = np.asarray(out.action) != np.asarray(batch.action)
    np.testing.assert_array_equal(out.action, np.where(flipped, -batch.action,
                                                       batch.action))
    for field in ("obs", "next_obs"):
        got, orig = np.asarray(getattr(out, field)), np.asarray(getattr(batch, field))
        np.testing.assert_array_equal(got[flipped], mirror_features(orig[flipped]))
        np.testing.assert_array_equal(got[~flipped], orig[~flipped])
    for field in ("reward", "terminated", "steps", "privileged"):
        np.testing.assert_array_equal(getattr(out, field), getattr(batch, field))
    assert abs(flipped.mean() - 0.5) < 0.03  # binomial(4000, 1/2): 4 sigma = 0.032
    jitted = jax.jit(mirror_half, static_argnums=2)(jax.random.key(1), batch,
                                                    mirror_features)
    jax.tree_util.tree_map(np.testing.assert_array_equal, jitted, out)
    other = mirror_half(jax.random.key(2), batch, mirror_features)
    assert not np.array_equal(other.action, out.action)
