"""Tests of the environment core `jaxpole.env.CartPole` against independent
references: a NumPy reward/termination (Eq. 40, 41), the reset's ranges and its one
uniform draw, `jaxpole.integrate.step`; jit = eager, vmap = loop, no retracing,
float32 and float64; bad input."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpole import env as E
from jaxpole.integrate import step as integrate_step
from jaxpole.params import CartPoleParams, table3_ranges


def _np_reward(task, s, rail=0.2, theta_limit=0.35):
    """Eq. (40)/(41) by hand: angle wrapped to [-pi, pi)."""
    x, th, thd = s[0], (s[2] + np.pi) % (2 * np.pi) - np.pi, s[3]
    w, pen = (10.0, 1000.0) if task == "swingup" else (5.0, 200.0)
    term = abs(x) > rail
    if task == "balance":
        term = term or abs(th) > theta_limit
    return -0.1 * (w * th**2 + x**2 + 0.05 * thd**2) - (pen if term else 0.0), term


def _state(s, plant=None, t=0):
    plant = plant if plant is not None else jax.tree_util.tree_map(
        jnp.float32, CartPoleParams())
    s = jnp.asarray(s, jnp.float32)
    return E.EnvState(state=s, plant=plant, time=jnp.int32(t),
                      episode_return=jnp.zeros((), s.dtype))


@pytest.mark.parametrize("task", E.TASKS)
def test_reward_and_termination_match_numpy(task):
    core = E.CartPole(task)
    p = core.default_params
    rng = np.random.default_rng(0)
    states = rng.uniform([-0.3, -2, -7, -10], [0.3, 2, 7, 10], size=(300, 4))
    states[:5, 2] = [np.pi, -np.pi, 0.349, 0.351, 3 * np.pi]  # wrap edges
    plant = jax.tree_util.tree_map(jnp.float32, CartPoleParams())
    r, term = jax.vmap(lambda s: core.reward(s, plant, p))(
        jnp.asarray(states, jnp.float32))
    ref = [_np_reward(task, s) for s in states]
    np.testing.assert_allclose(r, [a for a, _ in ref], rtol=1e-5, atol=1e-4)
    np.testing.assert_array_equal(term, [b for _, b in ref])
    assert np.any(term) and not np.all(term)


def _np_uniform16(key, n):
    """NumPy reference of `uniform16`: counter-mode MurmurHash3 finaliser of the
    key's two words, two 16-bit uniforms per word."""
    k0, k1 = (np.uint32(w) for w in np.asarray(jax.random.key_data(key)).ravel()[:2])

    def fmix(h):
        h = np.uint32(h)
        h ^= h >> np.uint32(16)
        h = np.uint32((int(h) * 0x85EBCA6B) % 2**32)
        h ^= h >> np.uint32(13)
        h = np.uint32((int(h) * 0xC2B2AE35) % 2**32)
        return h ^ (h >> np.uint32(16))

    out = []
    for i in range((n + 1) // 2):
        w = int(fmix(k0 ^ fmix((int(k1) + (i + 1) * 0x9E3779B9) % 2**32)))
        out += [(w >> 16) / 65536.0, (w & 0xFFFF) / 65536.0]
    return np.array(out[:n])


def test_reset_maps_the_uniforms_onto_the_ranges():
    """Reference: the NumPy uniforms mapped by hand onto Table 3 (sorted field
    order) and the balance start ranges; J follows m and l as a uniform pole."""
    core = E.CartPole("balance")
    p = core.default_params
    key = jax.random.split(jax.random.key(3))[1]
    obs, st = core.reset(key, p)
    bounds = table3_ranges().bounds
    lo = [b[0] for b in bounds.values()] + [-0.03, -0.2, -0.17, -4.0]
    hi = [b[1] for b in bounds.values()] + [0.03, 0.2, 0.17, 4.0]
    u = _np_uniform16(key, len(lo))
    np.testing.assert_allclose(np.stack(E.uniform16(key, len(lo))), u, rtol=0,
                               atol=0)
    raw = jax.random.key_data(key)  # the same words as a raw uint32 key
    np.testing.assert_array_equal(np.stack(E.uniform16(raw, len(lo))), u)
    want = np.array(lo) + (np.array(hi) - np.array(lo)) * u
    for i, name in enumerate(bounds):
        np.testing.assert_allclose(getattr(st.plant, name), want[i], rtol=1e-6)
    np.testing.assert_allclose(st.state, want[len(bounds):], rtol=1e-5, atol=1e-7)
    m, l_ = float(st.plant.pole_mass), float(st.plant.pole_com)
    np.testing.assert_allclose(st.plant.pole_inertia, m * l_**2 / 3, rtol=1e-5)
    np.testing.assert_allclose(obs, E.features(st.state), atol=0)
    assert int(st.time) == 0 and float(st.episode_return) == 0.0


@pytest.mark.parametrize("seeds", ["split", "sequential"])
def test_uniform16_moments_and_independence(seeds):
    """Uniform on [0, 1): mean 1/2, variance 1/12, no correlation between the
    numbers of one key nor between neighbouring keys (split or seeds 0, 1, 2...)."""
    n_keys = 20000
    if seeds == "split":
        keys = jax.random.split(jax.random.key(0), n_keys)
    else:
        keys = jax.vmap(jax.random.key)(jnp.arange(n_keys))
    u = np.asarray(jax.vmap(lambda k: jnp.stack(E.uniform16(k, 9)))(keys), float)
    assert u.min() >= 0 and u.max() < 1
    se = 1 / np.sqrt(12 * n_keys)
    np.testing.assert_allclose(u.mean(axis=0), 0.5, atol=5 * se)
    np.testing.assert_allclose(u.var(axis=0), 1 / 12, rtol=0.03)
    corr = np.corrcoef(np.concatenate([u[1:], u[:-1]], axis=1).T)
    off = corr[~np.eye(18, dtype=bool)]
    assert np.abs(off).max() < 5 / np.sqrt(n_keys)
    hist, _ = np.histogram(u[:, 0], bins=16, range=(0, 1))
    assert np.abs(hist / n_keys * 16 - 1).max() < 0.15


@pytest.mark.parametrize("task", E.TASKS)
def test_reset_ranges_over_many_keys(task):
    core = E.CartPole(task)
    p = core.default_params
    _, st = jax.vmap(core.reset, in_axes=(0, None))(
        jax.random.split(jax.random.key(1), 2000), p)
    for name, (lo, hi) in table3_ranges().bounds.items():
        v = np.asarray(getattr(st.plant, name))
        assert v.min() >= lo - 1e-6 and v.max() <= hi + 1e-6
        assert v.max() - v.min() > 0.9 * (hi - lo)  # spread over the range
    s = np.asarray(st.state)
    for i, r in enumerate(("x0", "v0", "theta0", "theta_dot0")):
        lo, hi = E.INITIAL_RANGES[task][r]
        assert s[:, i].min() >= lo - 1e-6 and s[:, i].max() <= hi + 1e-6
    if task == "swingup":
        np.testing.assert_allclose(s[:, 2], np.pi, rtol=1e-6)
        np.testing.assert_array_equal(s[:, 3], 0.0)
    # exploring starts and a fixed plant are params, not new code paths
    p2 = p.replace(theta0=jnp.array([-3.0, 3.0]), randomise=jnp.asarray(False))
    _, st2 = jax.vmap(core.reset, in_axes=(0, None))(
        jax.random.split(jax.random.key(1), 500), p2)
    assert np.asarray(st2.state[:, 2]).min() < -2.5
    np.testing.assert_allclose(st2.plant.cart_mass, 1.06, rtol=1e-6)
    np.testing.assert_allclose(st2.plant.pole_inertia,
                               CartPoleParams().pole_inertia, rtol=1e-6)


def test_step_equals_integrate_step_and_clips_the_force():
    core = E.CartPole("swingup")
    p = core.default_params
    _, st = core.reset(jax.random.key(0), p)
    for action, applied in ((2.5, 2.5), (40.0, 6.0), (-np.inf, -6.0)):
        obs, new, r, term, trunc, info = core.step_env(
            jax.random.key(1), st, jnp.float32(action), p)
        want = integrate_step(st.plant, st.state, jnp.float32(applied), 0.02,
                              method="rk4", substeps=2, friction="exact")
        np.testing.assert_allclose(new.state, want, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(info["final_state"], want, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(info["substates"][-1], want, rtol=1e-6, atol=1e-7)
        half = integrate_step(st.plant, st.state, jnp.float32(applied), 0.01,
                              method="rk4", substeps=1, friction="exact")
        np.testing.assert_allclose(info["substates"][0], half, rtol=1e-6, atol=1e-7)
        assert float(info["force"]) == applied
        np.testing.assert_allclose(obs, E.features(want), rtol=1e-6, atol=1e-7)
        rr, _ = _np_reward("swingup", np.asarray(want, float))
        np.testing.assert_allclose(r, rr, rtol=1e-5)
        assert int(new.time) == 1 and not bool(term | trunc)


def test_truncation_success_return_and_auto_reset():
    """5-step episodes held at rest upright (no force, no motion): truncated at step
    5 with success, the return the sum of the rewards, then a fresh episode."""
    core = E.CartPole("swingup", episode_seconds=0.1)
    p = core.default_params
    st = _state([0.0, 0.0, 0.0, 0.0])
    total = 0.0
    for i in range(5):
        obs, st, r, term, trunc, info = core.step(jax.random.key(i), st, 0.0, p)
        total += float(r)
        assert not bool(term)
        assert bool(trunc) == (i == 4)
    assert bool(info["success"]) and int(info["episode_length"]) == 5
    np.testing.assert_allclose(info["episode_return"], total, rtol=1e-6)
    np.testing.assert_allclose(info["final_obs"], E.features(info["final_state"]))
    assert int(st.time) == 0 and float(st.episode_return) == 0.0
    np.testing.assert_allclose(st.state[2], np.pi, rtol=1e-6)  # hanging again
    np.testing.assert_allclose(obs, E.features(st.state))
    # hanging at the time limit: truncated, but no swing-up success
    st = _state([0.0, 0.0, np.pi, 0.0], t=4)
    *_, trunc, info = core.step(jax.random.key(0), st, 0.0, p)
    assert bool(trunc) and not bool(info["success"])


def test_rail_and_angle_terminate_with_the_penalty():
    su, ba = E.CartPole("swingup"), E.CartPole("balance")
    st = _state([0.199, 1.0, np.pi, 0.0])
    _, st2, r, term, trunc, info = su.step(jax.random.key(0), st, 6.0,
                                           su.default_params)
    x = float(info["final_state"][0])
    assert x > 0.2 and bool(term) and not bool(trunc) and not bool(info["success"])
    np.testing.assert_allclose(
        r, _np_reward("swingup", np.asarray(info["final_state"], float))[0], rtol=1e-5)
    assert float(r) < -1000
    assert int(st2.time) == 0  # reset
    _, _, r, term, *_ = ba.step(jax.random.key(0), _state([0, 0, 0.36, 0]), 0.0,
                                ba.default_params)
    assert bool(term) and float(r) < -200
    # success of balance: survive to the limit at any angle below the limit
    ba5 = E.CartPole("balance", episode_seconds=0.02)
    *_, trunc, info = ba5.step(jax.random.key(0), _state([0, 0, 0.2, 0]), 0.0,
                               ba5.default_params)
    assert bool(trunc) and bool(info["success"])


def test_plant_features_reference():
    core = E.CartPole("swingup")
    p = core.default_params
    _, st = core.reset(jax.random.key(5), p)
    *_, info = core.step(jax.random.key(6), st, 0.0, p)
    want = [2 * (float(getattr(st.plant, n)) - lo) / (hi - lo) - 1
            for n, (lo, hi) in table3_ranges().bounds.items()]
    np.testing.assert_allclose(info["plant_features"], want, rtol=1e-5, atol=1e-6)
    assert np.all(np.abs(want) <= 1)


def _rollout(env, p, key, n=3):
    obs, st = env.reset(key, p)
    out = []
    for i in range(n):
        a = 6.0 * jnp.sin(0.7 * i)
        obs, st, r, term, trunc, info = env.step(jax.random.fold_in(key, i), st, a, p)
        out.append((obs, r, term, trunc, info["final_obs"]))
    return out, st


@pytest.mark.parametrize("task", E.TASKS)
def test_jit_equals_eager_and_vmap_equals_loop(task):
    core = E.CartPole(task, episode_seconds=0.1)
    p = core.default_params
    key = jax.random.key(2)
    with jax.disable_jit():
        eager, st_e = _rollout(core, p, key)
    jitted, st_j = jax.jit(lambda k: _rollout(core, p, k))(key)
    chex.assert_trees_all_close(eager, jitted, rtol=1e-5, atol=1e-5)
    chex.assert_trees_all_close(st_e, st_j, rtol=1e-5, atol=1e-5)
    keys = jax.random.split(key, 4)
    actions = jnp.array([-3.0, 0.0, 2.0, 7.0])
    obs, st = jax.vmap(core.reset, in_axes=(0, None))(keys, p)
    vout = jax.vmap(core.step, in_axes=(0, 0, 0, None))(keys, st, actions, p)
    for i in range(4):
        o, s = core.reset(keys[i], p)
        one = core.step(keys[i], s, actions[i], p)
        chex.assert_trees_all_close(jax.tree_util.tree_map(lambda v, i=i: v[i], vout),
                                    one, rtol=1e-6, atol=1e-6)


def test_no_retracing_over_params_and_states():
    core = E.CartPole("balance")

    @jax.jit
    @chex.assert_max_traces(n=1)
    def step(key, st, a, p):
        return core.step(key, st, a, p)

    p = core.default_params
    _, st = core.reset(jax.random.key(0), p)
    for i in range(3):
        p = p.replace(theta_limit=jnp.asarray(0.3 + 0.01 * i),
                      x0=jnp.asarray([-0.01 * i, 0.01 * i]))
        _, st, *_ = step(jax.random.key(i), st, jnp.float32(i), p)


def test_float64():
    with jax.enable_x64(True):
        core = E.CartPole("swingup")
        p = core.default_params
        obs, st = core.reset(jax.random.key(0), p)
        assert obs.dtype == jnp.float64 and st.plant.cart_mass.dtype == jnp.float64
        obs, st2, r, *_ , info = core.step_env(jax.random.key(0), st, 2.0, p)
        assert obs.dtype == st2.state.dtype == r.dtype == jnp.float64
        want = integrate_step(st.plant, st.state, 2.0, 0.02, method="rk4",
                              substeps=2, friction="exact")
        np.testing.assert_allclose(st2.state, want, rtol=1e-13, atol=1e-15)
        rr, _ = _np_reward("swingup", np.asarray(want))
        np.testing.assert_allclose(r, rr, rtol=1e-12)


def test_bad_actions():
    core = E.CartPole("swingup")
    p = core.default_params
    _, st = core.reset(jax.random.key(0), p)
    k = jax.random.key(1)
    for bad in (jnp.zeros(2), jnp.zeros((1, 1)), np.zeros(3)):
        with pytest.raises(ValueError, match="action must be one force"):
            core.step(k, st, bad, p)
        with pytest.raises(ValueError, match="action must be one force"):
            jax.jit(core.step)(k, st, bad, p)
    for bad in (jnp.array(True), jnp.array(1 + 2j), "push"):
        with pytest.raises(TypeError, match="action must"):
            core.step(k, st, bad, p)
    core.step(k, st, jnp.zeros(1), p)  # (1,) is one force
    core.step(jax.random.PRNGKey(1), st, 0.0, p)  # a raw uint32 key works too
    core.step(k, st, 2, p)  # an int force
    # NaN: terminated, flagged, the state never NaN
    obs, st2, r, term, trunc, info = jax.jit(core.step)(k, st, jnp.nan, p)
    assert bool(term) and bool(info["nonfinite"]) and not bool(trunc)
    assert np.all(np.isfinite(obs)) and np.all(np.isfinite(st2.state))
    assert np.isfinite(float(r)) and np.all(np.isfinite(info["final_obs"]))


def test_bad_settings():
    with pytest.raises(ValueError, match="task must be one of"):
        E.CartPole("walk")
    with pytest.raises(ValueError, match="dt must be"):
        E.CartPole(dt=0.0)
    with pytest.raises(ValueError, match="episode_seconds"):
        E.CartPole(episode_seconds=0.001)
    with pytest.raises(ValueError, match="substeps"):
        E.CartPole(substeps=0)


def test_mirror_features_is_the_plants_symmetry():
    """`mirror_features` against its definition: the features of the mirrored state
    [-x, -x_dot, -theta, -theta_dot]; and the claim it rests on: a step of the
    mirrored state under -F is the mirror of the step (exact stick-slip friction,
    RK4), with the same reward (Eq. 40/41) and termination."""
    rng = np.random.default_rng(3)
    states = rng.uniform([-0.25, -2, -7, -10], [0.25, 2, 7, 10], size=(200, 4))
    states[:20, 1] = 0.0  # the cart at rest: Coulomb friction's stick branch
    forces = rng.uniform(-6, 6, size=200)
    forces[:10] = 0.0
    flip = np.array([-1.0, -1.0, -1.0, -1.0])
    for dtype, x64 in ((jnp.float32, False), (jnp.float64, True)):
        with jax.enable_x64(x64):
            s = jnp.asarray(states, dtype)
            m = E.mirror_features(E.features(s))
            assert m.dtype == dtype
            np.testing.assert_array_equal(m, E.features(s * flip))  # exact: signs
    plant = jax.tree_util.tree_map(jnp.float32, CartPoleParams())

    def advance(st, f):
        return integrate_step(plant, st, f, 0.02, method="rk4", substeps=2,
                              friction="exact")

    s = jnp.asarray(states, jnp.float32)
    f = jnp.asarray(forces, jnp.float32)
    new = jax.vmap(advance)(s, f)
    new_mirrored = jax.vmap(advance)(s * flip, -f)
    np.testing.assert_allclose(new_mirrored, new * flip, rtol=1e-5, atol=1e-6)
    for task in E.TASKS:
        core = E.CartPole(task)
        reward = jax.vmap(lambda x, c=core: c.reward(x, plant, c.default_params))
        (r, term), (rm, tm) = reward(new), reward(new_mirrored)
        np.testing.assert_allclose(rm, r, rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(tm, term)
    history = jnp.concatenate([E.features(s), E.features(new)], axis=-1)  # 2 frames
    np.testing.assert_allclose(
        E.mirror_features(history),
        jnp.concatenate([E.features(s * flip), E.features(new * flip)], -1),
        atol=1e-6)
    with pytest.raises(ValueError, match="whole number of 5-feature frames"):
        E.mirror_features(jnp.zeros((3, 7)))
