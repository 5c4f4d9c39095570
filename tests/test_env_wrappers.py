"""Tests of the wrappers of `jaxpole.env`: the noise statistics, the filter equal to
`jaxpole.controllers.make_filtered` on the same measurements, the history's order,
the hand-over's switching, ``final_obs`` transformed like ``obs``, jit/vmap."""

import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpole import env as E
from jaxpole.controller import Controller
from jaxpole.controllers.observer import make_filtered
from jaxpole.integrate import step as integrate_step
from jaxpole.params import nominal
from jaxpole.plant import paper_sensor_noise


def _core_state(env, key, p):
    return env.reset(key, p)


def test_observation_noise_statistics_and_state_space():
    core = E.CartPole("swingup")
    p = core.default_params
    var = np.array([0.01, 0.04, 0.0, 0.09, 0.25])
    noisy = E.ObservationNoise(core, variance=var)
    keys = jax.random.split(jax.random.key(0), 4000)
    obs, st = jax.jit(jax.vmap(noisy.reset, in_axes=(0, None)))(keys, p)
    err = np.asarray(obs) - np.asarray(E.features(st.state))
    np.testing.assert_allclose(err.std(axis=0), np.sqrt(var), rtol=0.05, atol=1e-7)
    np.testing.assert_allclose(err.mean(axis=0), 0.0, atol=0.02)
    # "state": the features of jaxpole.plant.measure of the true state
    ns = E.ObservationNoise(core, variance=0.01, space="state")
    key = jax.random.key(4)
    obs, st = ns.reset(key, p)
    k_env, k_obs = jax.random.split(key)
    _, cst = core.reset(k_env, p)
    y = cst.state + 0.1 * jax.random.normal(k_obs, (4,))
    np.testing.assert_allclose(obs, E.features(y), rtol=1e-6, atol=1e-7)
    assert np.isclose(obs[2] ** 2 + obs[3] ** 2, 1.0, atol=1e-6)  # still on the circle


def _constant_force(force):
    return Controller(
        data=jnp.float32(force),
        init_fn=lambda data, key: jnp.zeros(()),
        act_fn=lambda data, state, obs, key: (data, state),
        period=0.02,
        name="constant",
    )


@pytest.mark.parametrize("substeps", [2, pytest.param(4, marks=pytest.mark.slow)])
def test_filter_equals_make_filtered_on_the_same_measurements(substeps):
    """The wrapper's measurements (the true state at every 0.01 s, redrawn here from
    its keys) fed to the evaluation's filtered controller give the same estimates."""
    core = E.CartPole("swingup", substeps=substeps)
    fe = E.FilteredObservation(core, variance=0.01)
    p = core.default_params
    noise = paper_sensor_noise()
    key = jax.random.key(0)
    obs, st = fe.reset(key, p)
    k_env, k_obs = jax.random.split(key)
    _, cst = core.reset(k_env, p)
    y0 = cst.state + 0.1 * jax.random.normal(k_obs, (4,))
    force = 2.5
    filtered = make_filtered(_constant_force(force), nominal(), noise)
    fstate = filtered.init(jax.random.key(1))
    act = jax.jit(filtered.act)
    _, fstate = act(fstate, y0, jax.random.key(2))
    np.testing.assert_allclose(st.estimate, fstate.estimate, atol=1e-7)
    np.testing.assert_allclose(obs, E.features(y0), atol=1e-7)
    truth = cst.state
    step_env = jax.jit(fe.step_env)
    for i in range(4):
        k = jax.random.key(10 + i)
        obs, st, *_, info = step_env(k, st, jnp.float32(force), p)
        _, k_obs = jax.random.split(k)
        for kj in jax.random.split(k_obs, 2):
            truth = integrate_step(cst.plant, truth, jnp.float32(force), 0.01,
                                   method="rk4", substeps=substeps // 2,
                                   friction="exact")
            y = truth + 0.1 * jax.random.normal(kj, (4,))
            _, fstate = act(fstate, y, jax.random.key(3))
        np.testing.assert_allclose(info["final_state"], truth, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(st.estimate, fstate.estimate, rtol=1e-4,
                                   atol=1e-5)
        np.testing.assert_allclose(st.covariance, fstate.covariance, rtol=1e-4,
                                   atol=1e-8)
        np.testing.assert_allclose(obs, E.features(fstate.estimate), atol=1e-5)
    # the estimate is better than the raw measurement's 0.1 on x
    assert abs(float(st.estimate[0] - truth[0])) < 0.1


def test_filtered_fraction_draws_per_episode_and_the_filter_runs_in_every_one():
    """``fraction``: a share of the episodes, drawn at each reset, observe x^; the
    others the exact features, with the same estimates and draws as fraction 1."""
    core = E.CartPole("swingup")
    p = core.default_params
    half, whole = E.FilteredObservation(core, fraction=0.5), E.FilteredObservation(core)
    keys = jax.random.split(jax.random.key(4), 400)
    reset = jax.jit(jax.vmap(half.reset, in_axes=(0, None)))
    obs, st = reset(keys, p)
    obs1, st1 = jax.jit(jax.vmap(whole.reset, in_axes=(0, None)))(keys, p)
    on = np.asarray(st.on)
    assert 0.4 < on.mean() < 0.6  # 400 draws of 1/2
    exact = jax.vmap(lambda s: E.features(core.true_state(s.env_state)))(st)
    np.testing.assert_array_equal(obs[on], obs1[on])
    np.testing.assert_array_equal(obs[~on], exact[~on])
    np.testing.assert_array_equal(st.estimate, st1.estimate)
    step = jax.jit(jax.vmap(half.step_env, in_axes=(0, 0, None, None)))
    step1 = jax.jit(jax.vmap(whole.step_env, in_axes=(0, 0, None, None)))
    k = jax.random.split(jax.random.key(5), 400)
    obs, st, *_, info = step(k, st, jnp.float32(1.0), p)
    obs1, st1, *_ = step1(k, st1, jnp.float32(1.0), p)
    np.testing.assert_array_equal(st.estimate, st1.estimate)  # filtered everywhere
    np.testing.assert_array_equal(obs[on], obs1[on])
    np.testing.assert_allclose(obs[~on], jax.vmap(E.features)(
        info["final_state"])[~on], atol=1e-6)
    assert np.array_equal(np.asarray(st.on), on)  # kept through the episode
    for bad in (-0.1, 1.5, True, "half"):
        with pytest.raises(ValueError, match="fraction"):
            E.FilteredObservation(core, fraction=bad)


def test_filter_bad_settings():
    core = E.CartPole()
    with pytest.raises(ValueError, match="variance > 0"):
        E.FilteredObservation(core, variance=[0.01, 0.0, 0.01, 0.01])
    with pytest.raises(ValueError, match="sensor_period"):
        E.FilteredObservation(core, sensor_period=0.015)
    with pytest.raises(ValueError, match="sensor_period"):
        E.FilteredObservation(E.CartPole(substeps=1))
    with pytest.raises(ValueError, match="exact features"):
        E.FilteredObservation(E.ObservationHistory(core, 2))
    with pytest.raises(ValueError, match="space must be"):
        E.ObservationNoise(core, space="ekf")
    with pytest.raises(ValueError, match="variance must be a scalar"):
        E.ObservationNoise(core, variance=[0.1, 0.1])
    with pytest.raises(ValueError, match="k must be"):
        E.ObservationHistory(core, 0)
    with pytest.raises(TypeError, match="env must be"):
        E.ObservationHistory("CartPole", 2)


def test_history_order_newest_first_and_reset_fill():
    core = E.CartPole("balance", episode_seconds=0.06)  # 3 steps
    hist = E.ObservationHistory(core, 3)
    assert hist.observation_size == 15
    p = core.default_params
    obs, st = hist.reset(jax.random.key(0), p)
    first = obs[:5]
    np.testing.assert_array_equal(obs.reshape(3, 5), jnp.tile(first, (3, 1)))
    seen = [first]
    for i in range(3):
        obs, st, r, term, trunc, info = hist.step(jax.random.key(i + 1), st, 1.0, p)
        if term | trunc:
            break
        seen.insert(0, obs[:5])
        np.testing.assert_allclose(obs[:5], E.features(st.env_state.state))
        want = (seen + [seen[-1]] * 3)[:3]
        np.testing.assert_array_equal(obs.reshape(3, 5), jnp.stack(want))
    assert bool(trunc)
    # final_obs: the history with the last frame; obs: the new episode's fill
    final = info["final_obs"].reshape(3, 5)
    np.testing.assert_allclose(final[0], E.features(info["final_state"]), atol=1e-7)
    np.testing.assert_array_equal(final[1:], jnp.stack(seen[:2]))
    np.testing.assert_array_equal(obs.reshape(3, 5), jnp.tile(obs[:5], (3, 1)))
    np.testing.assert_allclose(obs[:5], E.features(st.env_state.state))


def test_handover_switches_at_the_threshold():
    core = E.CartPole("swingup")

    def balancer(obs):
        return -4.0 + 0.0 * obs[0]

    ho = E.Handover(core, balancer, threshold=0.17)  # the callable-only form
    p = ho.default_params
    assert p.weights is None
    chex.assert_trees_all_equal(p.env, core.default_params)
    for theta, handed in ((0.1, True), (-0.16, True), (0.2, False), (np.pi, False)):
        pt = p.replace(theta0=jnp.array([theta, theta]),
                       theta_dot0=jnp.zeros(2), v0=jnp.zeros(2))
        assert isinstance(pt, E.HandoverParams)
        np.testing.assert_array_equal(pt.env.theta0, jnp.array([theta, theta]))
        obs, st = ho.reset(jax.random.key(0), pt)
        obs2, st2, r, term, trunc, info = ho.step(jax.random.key(1), st, 3.0, pt)
        assert bool(info["handed_over"]) == handed
        assert float(info["force"]) == (-4.0 if handed else 3.0)
        _, cst = core.reset(jax.random.key(0), pt.env)
        want = core.step(jax.random.key(1), cst, -4.0 if handed else 3.0, pt.env)
        chex.assert_trees_all_close(obs2, want[0])
        chex.assert_trees_all_close(st2.env_state, want[1])
    # the newest frame decides, through a history of noisy observations
    noisy = E.Handover(E.ObservationHistory(E.ObservationNoise(core), 2),
                       lambda o: o[0] * 0.0 + 1.0)
    obs, st = noisy.reset(jax.random.key(2), noisy.default_params)
    _, _, _, _, _, info = noisy.step(jax.random.key(3), st, 0.0,
                                     noisy.default_params)
    assert not bool(info["handed_over"])
    with pytest.raises(TypeError, match="apply_fn must be callable"):
        E.Handover(core, 3.0)


def _linear(weights, obs):
    """A balancer that is data: ``force = k . obs + b`` [N]."""
    return weights["k"] @ obs + weights["b"]


def test_handover_params_read_and_replace_through_to_the_inner_params():
    core = E.CartPole("swingup")
    w = dict(k=jnp.arange(5.0), b=jnp.float32(0.5))
    ho = E.Handover(E.ObservationHistory(core, 2), lambda w, o: _linear(w, o[:5]), w)
    p = ho.default_params
    inner = core.default_params
    assert p.weights is w
    chex.assert_trees_all_equal(p.env, inner)
    chex.assert_trees_all_equal((p.base, p.ranges), (inner.base, inner.ranges))
    assert p.max_steps_in_episode == inner.max_steps_in_episode
    np.testing.assert_array_equal(p.x0, inner.x0)
    q = p.replace(x0=jnp.zeros(2), theta0=jnp.ones(2), weights=dict(w, b=1.0))
    assert isinstance(q, E.HandoverParams) and float(q.weights["b"]) == 1.0
    np.testing.assert_array_equal(q.env.x0, [0.0, 0.0])
    np.testing.assert_array_equal(q.theta0, [1.0, 1.0])
    np.testing.assert_array_equal(q.v0, inner.v0)  # untouched
    assert q.replace(env=inner).env is inner
    with pytest.raises(TypeError, match="nonsense"):
        p.replace(nonsense=1.0)
    with pytest.raises(AttributeError, match="nonsense"):
        p.nonsense  # noqa: B018
    # nested hand-overs route through both
    two = E.Handover(ho, _linear, dict(k=jnp.ones(10), b=jnp.float32(0.0)))
    pp = two.default_params.replace(x0=jnp.full(2, 0.25))
    np.testing.assert_array_equal(pp.env.env.x0, [0.25, 0.25])
    assert pp.env.weights is w
    chex.assert_trees_all_equal(pp.base, inner.base)
    # pickle and copies keep the type and leaves
    import copy
    import pickle

    for back in (pickle.loads(pickle.dumps(q)), copy.deepcopy(q), copy.copy(q)):
        assert type(back) is E.HandoverParams
        chex.assert_trees_all_equal(back, q)
    with pytest.raises(TypeError, match="HandoverParams"):
        ho.reset(jax.random.key(0), inner)
    with pytest.raises(ValueError, match="params.weights must be None"):
        ho.reset(jax.random.key(0), p.replace(weights=None))


@pytest.mark.parametrize("x64", [False, True])
def test_handover_weights_are_data_one_program_vmap_equals_loop(x64):
    with jax.enable_x64(x64):
        core = E.CartPole("balance")
        dtype = jnp.result_type(float)
        gains = [jnp.array([2.0, 1.0, 20.0, 0.0, 2.0], dtype),
                 jnp.array([-1.0, 0.5, 5.0, 0.0, 1.0], dtype)]
        ws = [dict(k=g, b=jnp.asarray(0.25, dtype)) for g in gains]
        ho = E.Handover(core, _linear, ws[0])
        p = ho.default_params.replace(theta0=jnp.asarray([0.05, 0.05], dtype))
        traces = []

        def run(key, params):
            traces.append(1)  # a Python side effect: runs once per trace
            obs, st = ho.reset(key, params)
            out = ho.step(jax.random.key(1), st, jnp.asarray(3.0, dtype), params)
            return out[5]["force"], out[5]["handed_over"], obs

        jrun = jax.jit(run)
        key = jax.random.key(0)
        forces = []
        for w in ws:
            force, handed, obs = jrun(key, p.replace(weights=w))
            assert bool(handed) and force.dtype == dtype
            # independent reference: the dot product in NumPy, clipped to 6 N
            want = np.clip(np.dot(np.asarray(w["k"], float), np.asarray(obs, float))
                           + 0.25, -6.0, 6.0)
            np.testing.assert_allclose(float(force), want, rtol=1e-5)
            forces.append(float(force))
        assert len(traces) == 1 and jrun._cache_size() == 1
        assert forces[0] != forces[1]
        # vmap over keys AND over the two balancers = the loop
        stacked = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *ws)
        keys = jax.random.split(jax.random.key(5), 2)
        vf, vh, _ = jax.jit(jax.vmap(
            run, in_axes=(0, E.HandoverParams(env=None, weights=0))))(
            keys, p.replace(weights=stacked))
        for i in range(2):
            lf, lh, _ = jrun(keys[i], p.replace(weights=ws[i]))
            np.testing.assert_allclose(vf[i], lf, rtol=1e-6)
            assert bool(vh[i]) == bool(lh)


@pytest.mark.parametrize("x64", [False, True])
def test_hanging_starts_draw_the_hanging_rest_for_their_fraction(x64):
    with jax.enable_x64(x64):
        core = E.CartPole("swingup")
        p = core.default_params
        env = E.HangingStarts(core, 0.3)
        keys = jax.random.split(jax.random.key(3), 4000)
        obs, st = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, p)
        s = np.asarray(st.state)
        assert s.dtype == (np.float64 if x64 else np.float32)
        hanging = np.all(s == np.array([0.0, 0.0, np.pi, 0.0], s.dtype), axis=1)
        assert abs(hanging.mean() - 0.3) < 4 * np.sqrt(0.3 * 0.7 / 4000)
        # the hanging ones: the features of the rest; the others: the core's draw
        # (from the same inner key), the same plants for all
        np.testing.assert_array_equal(obs, E.features(st.state))
        k_core = jax.vmap(lambda k: jax.random.split(k)[0])(keys)
        obs_c, st_c = jax.vmap(core.reset, in_axes=(0, None))(k_core, p)
        np.testing.assert_allclose(s[~hanging], np.asarray(st_c.state)[~hanging],
                                   rtol=1e-6, atol=1e-7)  # jit against eager
        chex.assert_trees_all_close(st.plant, st_c.plant, rtol=1e-6)
        # an episode that ends starts again from the rest in its fraction: step's
        # auto-reset goes through the wrapper
        out = jax.jit(jax.vmap(env.step, in_axes=(0, 0, None, None)))(
            keys, st.replace(time=jnp.full_like(st.time, 499)), 0.0, p)
        s1 = np.asarray(out[1].state)
        again = np.all(s1 == np.array([0.0, 0.0, np.pi, 0.0], s1.dtype), axis=1)
        assert bool(np.all(out[4])) and 0.25 < again.mean() < 0.35
    # none and all (the core's own starts hang too, the cart off centre and moving)
    p = core.default_params
    for f, want in ((0.0, 0.0), (1.0, 1.0)):
        _, st = jax.vmap(E.HangingStarts(core, f).reset, in_axes=(0, None))(
            keys[:200], p)
        s = np.asarray(st.state)
        assert np.mean(np.all(s == np.array([0, 0, np.pi, 0], s.dtype), 1)) == want


def test_hanging_starts_bad_settings():
    core = E.CartPole("swingup")
    with pytest.raises(ValueError, match="fraction = 1.5 is invalid"):
        E.HangingStarts(core, 1.5)
    with pytest.raises(ValueError, match="fraction = True is invalid"):
        E.HangingStarts(core, True)
    with pytest.raises(ValueError, match="swing-up core CartPole"):
        E.HangingStarts(E.CartPole("balance"), 0.2)
    with pytest.raises(ValueError, match="directly"):
        E.HangingStarts(E.ObservationHistory(core, 2), 0.2)


COMPOSED = {
    "noise": lambda c: E.ObservationNoise(c),
    "state_noise": lambda c: E.ObservationNoise(c, space="state"),
    "history": lambda c: E.ObservationHistory(c, 3),
    # the filter inside a handover over a history: the composition the trainer uses
    "handover": lambda c: E.Handover(E.ObservationHistory(E.FilteredObservation(c), 2),
                                     lambda o: -10.0 * o[0]),
}


@pytest.mark.parametrize("name", sorted(COMPOSED))
def test_final_obs_is_the_step_env_observation_and_vmap_equals_loop(name):
    core = E.CartPole("balance", episode_seconds=0.04)
    env = COMPOSED[name](core)
    p = env.default_params
    keys = jax.random.split(jax.random.key(7), 3)
    actions = jnp.array([-1.0, 0.5, 2.0])
    obs, st = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, p)
    assert obs.shape == (3, env.observation_size)
    def both(k, s, a):  # step and, from its first key, step_env: one program
        return env.step(k, s, a, p), env.step_env(jax.random.split(k)[0], s, a, p)

    one, batch = jax.jit(both), jax.jit(jax.vmap(both))
    for i in range(2):
        ks = jax.random.split(jax.random.key(i), 3)
        out, out_env = batch(ks, st, actions)
        np.testing.assert_allclose(out[5]["final_obs"], out_env[0], rtol=1e-6,
                                   atol=1e-7)
        for b in range(3):
            at_b = functools.partial(jax.tree_util.tree_map, lambda v, b=b: v[b])
            chex.assert_trees_all_close(at_b((out, out_env)),
                                        one(ks[b], at_b(st), actions[b]),
                                        rtol=1e-5, atol=1e-6)
        st = out[1]
    assert bool(jnp.all(out[4] | out[3]))  # 2 steps: every episode ended
    # after the reset obs is the new episode's, not the final one
    assert not np.allclose(out[0], out[5]["final_obs"])


def test_wrappers_float64_and_nan_action():
    with jax.enable_x64(True):
        core = E.CartPole("balance")
        env = E.ObservationHistory(E.FilteredObservation(core), 2)
        p = core.default_params
        obs, st = env.reset(jax.random.key(0), p)
        step = jax.jit(env.step)
        obs, st, r, term, trunc, info = step(jax.random.key(1), st, 1.0, p)
        assert obs.dtype == st.env_state.estimate.dtype == jnp.float64
        obs, st, r, term, trunc, info = step(jax.random.key(2), st, jnp.nan, p)
        assert bool(term) and bool(info["nonfinite"])
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(info["final_obs"]))
        assert np.all(np.isfinite(st.env_state.estimate))
    with pytest.raises(ValueError, match="action must be one force"):
        env.step(jax.random.key(0), st, jnp.zeros(3), p)
