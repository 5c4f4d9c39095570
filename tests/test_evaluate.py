"""Tests of batched evaluation and the success definition (jaxpole.evaluate)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpole.controllers.base import make_constant, make_linear_feedback
from jaxpole.evaluate import (
    FAILURE_NAMES,
    HOLD_TIME,
    EpisodeMetrics,
    episode_metrics,
    evaluate,
    summarize,
)
from jaxpole.params import CartPoleParams, sample_params, stack_params
from jaxpole.plant import paper_sensor_noise
from jaxpole.simulate import Rollout, simulate

K_PAPER = jnp.array([-4.4721, -6.3036, -49.6229, -10.8670])
KEY = jax.random.PRNGKey(3)


def _rollout(theta, x=None, cmd=None, nonfinite=None, L=0.2):
    theta = np.asarray(theta, float)
    n = theta.shape[0] - 1
    x = np.zeros(n + 1) if x is None else np.asarray(x, float)
    states = np.stack([x, np.zeros(n + 1), theta, np.zeros(n + 1)], axis=1)
    cmd = np.zeros(n) if cmd is None else np.asarray(cmd, float)
    nf = np.zeros(n + 1, bool) if nonfinite is None else np.asarray(nonfinite)
    return Rollout(states=jnp.asarray(states), observations=jnp.asarray(states[:-1]),
                   commanded=jnp.asarray(cmd), forces=jnp.clip(jnp.asarray(cmd), -6, 6),
                   rail_hit=jnp.asarray(np.abs(x) > L), nonfinite=jnp.asarray(nf))


P1 = CartPoleParams()
DT = 0.5  # hand examples: 20 s = 40 steps, hold window = last 10 steps + final state


def test_metrics_hand_examples():
    n = 40
    # hanging for 5 s, then upright (at 2 pi - 0.05: wrapped) to the end: success
    theta = np.where(np.arange(n + 1) * DT < 5.0, np.pi, 2 * np.pi - 0.05)
    cmd = np.where(np.arange(n) < 4, 8.0, 1.0)  # 4 steps beyond the 6 N bound
    m = episode_metrics(_rollout(theta, cmd=cmd), P1, DT)
    assert bool(m.success) and int(m.failure) == 0
    assert float(m.time_to_upright) == 5.0
    assert float(m.saturation_time) == pytest.approx(4 * DT)
    # effort of the applied force: 4 steps at 6 N (clipped), 36 at 1 N
    assert float(m.effort) == pytest.approx(DT * (4 * 36 + 36 * 1))
    assert float(m.final_angle_error) == pytest.approx(0.05, rel=1e-5)

    # up at 5 s, falls at 17 s (inside the final 5 s): fell after upright
    theta2 = theta.copy()
    theta2[34:] = 0.5
    m = episode_metrics(_rollout(theta2), P1, DT)
    assert int(m.failure) == 2 and not bool(m.success)
    # one step outside the tolerance exactly at the start of the window -> fails
    theta3 = theta.copy()
    theta3[n - int(HOLD_TIME / DT)] = 0.1001
    assert int(episode_metrics(_rollout(theta3), P1, DT).failure) == 2
    theta3[n - int(HOLD_TIME / DT)] = 0.0999
    assert int(episode_metrics(_rollout(theta3), P1, DT).failure) == 0
    # never upright
    m = episode_metrics(_rollout(np.full(n + 1, 3.0)), P1, DT)
    assert int(m.failure) == 3 and float(m.time_to_upright) == np.inf
    # first upright inside the final window (at 17.5 s), not held: too late -> 3
    late = np.full(n + 1, 3.0)
    late[35:38] = 0.0
    m = episode_metrics(_rollout(late), P1, DT)
    assert int(m.failure) == 3 and float(m.time_to_upright) == 17.5
    # first upright exactly when the window starts (15 s) and held: success
    late[30:] = 0.0
    assert int(episode_metrics(_rollout(late), P1, DT).failure) == 0
    # rail hit beats success
    x = np.zeros(n + 1)
    x[3] = 0.21
    m = episode_metrics(_rollout(theta, x=x), P1, DT)
    assert int(m.failure) == 1 and float(m.max_abs_x) == pytest.approx(0.21)
    # non-finite beats everything
    nf = np.zeros(n + 1, bool)
    nf[20:] = True
    assert int(episode_metrics(_rollout(theta, x=x, nonfinite=nf), P1, DT).failure) == 4


def test_evaluate_matches_a_loop_of_simulate():
    params = sample_params(jax.random.PRNGKey(0), n=3)
    states0 = jnp.array([[0.0, 0.0, 0.05, 0.0], [0.01, 0.1, -0.08, 0.3],
                         [0.0, 0.0, np.pi, 0.0]])
    c = make_linear_feedback(K_PAPER)
    # without friction compensation the cart sticks (Coulomb 2 N), so frictionless
    m = evaluate(c, params, KEY, states0=states0, duration=6.0, friction="none")
    keys = jax.random.split(KEY, 3)
    for i in range(3):
        p = jax.tree_util.tree_map(lambda v, i=i: v[i], params)
        r = simulate(p, c, states0[i], keys[i], n_steps=600, dt=0.01, friction="none")
        one = episode_metrics(r, p, 0.01)
        for f in ("success", "max_abs_x", "effort", "failure", "final_angle_error"):
            np.testing.assert_allclose(getattr(m, f)[i], getattr(one, f), rtol=1e-6)
    # LQR from a small tilt balances; from hanging the linear law cannot swing up
    assert m.success.tolist()[:2] == [True, True]
    assert int(m.failure[2]) != 0


def test_passive_hanging_never_upright_and_shapes():
    params = stack_params([CartPoleParams(), CartPoleParams(pole_mass=0.1)])
    m = evaluate(make_constant(0.0), params, KEY, duration=5.0)
    assert isinstance(m, EpisodeMetrics)
    for f in m.__dataclass_fields__:
        assert getattr(m, f).shape == (2,), f
    assert m.failure.tolist() == [3, 3]
    np.testing.assert_array_equal(m.max_abs_x, 0.0)
    np.testing.assert_array_equal(m.effort, 0.0)
    s = summarize(m)
    assert s["n"] == 2 and s["success_rate"] == 0.0
    assert s["failure_counts"]["never_upright"] == 2
    assert set(s["failure_counts"]) == set(FAILURE_NAMES)
    assert np.isnan(s["time_to_upright"]["mean"]) and s["n_reached"] == 0


def test_same_key_same_result_with_noise_and_sharding():
    params = sample_params(jax.random.PRNGKey(1), n=4)
    states0 = jnp.array([0.0, 0.0, 0.05, 0.0])
    c = make_linear_feedback(K_PAPER)
    kw = dict(states0=states0, duration=5.0, realism=paper_sensor_noise())
    a = evaluate(c, params, KEY, **kw)
    b = evaluate(c, params, KEY, **kw)
    d = evaluate(c, params, KEY, shard=True, **kw)
    e = evaluate(c, params, jax.random.PRNGKey(4), **kw)
    np.testing.assert_array_equal(a.effort, b.effort)
    np.testing.assert_allclose(a.effort, d.effort, rtol=1e-5)
    assert not np.array_equal(a.effort, e.effort)


def test_sharded_evaluation_takes_a_controller_committed_to_one_device():
    # the outputs of a jitted function (a freshly trained actor) are committed to
    # one device; evaluate(shard=True) replicates them instead of failing in XLA
    params = sample_params(jax.random.PRNGKey(1), n=4)
    kw = dict(states0=jnp.array([0.0, 0.0, 0.05, 0.0]), duration=5.0)
    c = make_linear_feedback(K_PAPER)
    committed = c.replace(data=jax.device_put(c.data, jax.devices()[0]))
    want = evaluate(c, params, KEY, **kw)
    got = evaluate(committed, params, KEY, shard=True, **kw)
    np.testing.assert_allclose(got.effort, want.effort, rtol=1e-5)


def test_batched_controller():
    params = sample_params(jax.random.PRNGKey(2), n=2)
    gains = jnp.stack([K_PAPER, 0.0 * K_PAPER])
    c = make_linear_feedback(gains)
    m = evaluate(c, params, KEY, states0=jnp.array([0.0, 0.0, 0.05, 0.0]),
                 duration=5.0, batched_controller=True, friction="none")
    assert m.success.tolist() == [True, False]
    with pytest.raises(ValueError, match="leading axis 2"):
        evaluate(make_linear_feedback(K_PAPER), params, KEY, duration=5.0,
                 batched_controller=True)


def test_bad_inputs():
    c = make_constant(0.0)
    batch = sample_params(KEY, n=2)
    with pytest.raises(ValueError, match="params must be a batch"):
        evaluate(c, CartPoleParams(), KEY)
    with pytest.raises(ValueError, match="states0"):
        evaluate(c, batch, KEY, states0=jnp.zeros((3, 4)))
    with pytest.raises(ValueError, match="duration"):
        evaluate(c, batch, KEY, duration=4.0)
    with pytest.raises(ValueError, match="whole number"):
        evaluate(c, batch, KEY, duration=5.005, dt=0.01)
    with pytest.raises(ValueError, match="dt"):
        evaluate(c, batch, KEY, dt=-0.01)
    with pytest.raises(TypeError, match="controller"):
        evaluate(lambda o: 0.0, batch, KEY)
    with pytest.raises(ValueError, match="divisible"):
        evaluate(c, sample_params(KEY, n=3), KEY, duration=5.0, shard=True)


def test_one_compile_per_structure():
    from jaxpole.controllers import model_based_from_params
    from jaxpole.evaluate import _evaluate_jit

    a = sample_params(jax.random.PRNGKey(10), n=2)
    b = sample_params(jax.random.PRNGKey(11), n=2)
    evaluate(model_based_from_params(a), a, KEY, duration=5.0, batched_controller=True)
    size = _evaluate_jit._cache_size()
    # new plants, new key, a freshly built controller with other gains: no retrace
    m = evaluate(model_based_from_params(b, f_max=2.5), b, jax.random.PRNGKey(9),
                 duration=5.0, batched_controller=True)
    assert _evaluate_jit._cache_size() == size
    assert m.success.shape == (2,)


def _with(plants, **fields):
    return CartPoleParams.tree_unflatten(
        None, [fields.get(n, getattr(plants, n)) for n in plants.asdict()])


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_invalid_plant_is_its_own_failure_with_nan_metrics(dtype):
    with jax.enable_x64(dtype == "float64"):
        plants = sample_params(jax.random.PRNGKey(1), n=4)
        ctrl = make_constant(1.0)  # pushes the cart: finite, varied metrics
        bad = _with(plants,
                    cart_mass=plants.cart_mass.at[1].set(-1.0),
                    pole_mass=plants.pole_mass.at[2].set(jnp.nan),
                    viscous_friction=plants.viscous_friction.at[3].set(-0.5))
        # concrete: refused before any work, naming the field, value and index
        with pytest.raises(ValueError, match=r"evaluate: CartPoleParams.cart_mass = "
                                             r"-1.0 at batch index \(1,\)"):
            evaluate(ctrl, bad, KEY, duration=5.0)
        # traced (the same plants inside jit): flagged per episode
        m = jax.jit(lambda b: evaluate(ctrl, b, KEY, duration=5.0))(bad)
        ref = evaluate(ctrl, plants, KEY, duration=5.0)
        assert FAILURE_NAMES[5] == "invalid_plant"
        np.testing.assert_array_equal(m.failure, [int(ref.failure[0]), 5, 5, 5])
        assert not np.any(np.asarray(m.success)[1:])
        for field in ("time_to_upright", "max_abs_x", "final_angle_error", "effort",
                      "saturation_time"):
            v = np.asarray(getattr(m, field))
            assert v.dtype == np.dtype(dtype)
            assert np.isnan(v[1:]).all(), field
            np.testing.assert_array_equal(v[0], np.asarray(getattr(ref, field))[0])
        s = summarize(m)
        assert s["failure_counts"]["invalid_plant"] == 3
        assert sum(s["failure_counts"].values()) == 4
        assert s["max_abs_x"]["max"] == pytest.approx(float(ref.max_abs_x[0]))

        if dtype == "float64":
            return  # the jitted sampling below: float32 is enough

        # plants sampled under jit from an inverted range: all invalid_plant
        @jax.jit
        def run(lo, hi):
            from jaxpole.params import ParamRanges

            ps = sample_params(KEY, ParamRanges({"pole_mass": (lo, hi)}), n=2)
            return evaluate(make_constant(0.0), ps, KEY, duration=5.0).failure

        np.testing.assert_array_equal(run(0.14, 0.1), [5, 5])
        np.testing.assert_array_equal(run(0.1, 0.14), [3, 3])  # never upright


def test_wilson_interval_against_hand_values():
    from jaxpole.evaluate import wilson_interval

    # Wilson (1927) by hand, z = 1.96: 8 of 10 -> (0.4902, 0.9433);
    # 0 of 10 -> (0, 0.2775); 10 of 10 -> (0.7225, 1)
    np.testing.assert_allclose(wilson_interval(8, 10), (0.4902, 0.9433), atol=1e-4)
    np.testing.assert_allclose(wilson_interval(0, 10), (0.0, 0.2775), atol=1e-4)
    np.testing.assert_allclose(wilson_interval(10, 10), (0.7225, 1.0), atol=1e-4)
    # an independent formula: the roots in p of (k/n - p)^2 = z^2 p (1 - p) / n
    k, n, z = 37, 50, 1.959963984540054
    a, b, c = 1 + z * z / n, -(2 * k / n + z * z / n), (k / n) ** 2
    roots = np.sort(np.roots([a, b, c]))
    np.testing.assert_allclose(wilson_interval(k, n), roots, rtol=1e-12)
    assert all(np.isnan(wilson_interval(0, 0)))
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(11, 10)


def test_summary_percentiles_and_interval():
    n = 20
    m = EpisodeMetrics(
        success=jnp.arange(n) < 15, time_to_upright=jnp.arange(n, dtype=float),
        max_abs_x=jnp.full(n, 0.1), final_angle_error=jnp.zeros(n),
        effort=jnp.ones(n), saturation_time=jnp.zeros(n),
        failure=jnp.where(jnp.arange(n) < 15, 0, 1).astype(jnp.int32))
    from jaxpole.evaluate import wilson_interval

    s = summarize(m)
    assert s["time_to_upright"]["p90"] == pytest.approx(np.percentile(np.arange(n), 90))
    lo, hi = s["success_ci95"]
    assert lo < 0.75 < hi and (lo, hi) == pytest.approx(wilson_interval(15, 20))


def test_no_retrace_through_evaluate(monkeypatch):
    import importlib

    import chex

    ev = importlib.import_module("jaxpole.evaluate")  # the module, not the function

    counted = jax.jit(chex.assert_max_traces(ev._evaluate_impl, n=1),
                      static_argnames=ev._STATIC)
    monkeypatch.setattr(ev, "_evaluate_jit", counted)
    chex.clear_trace_counter()
    from jaxpole.controllers import model_based_from_params

    for seed in (20, 21, 22):  # new plants, keys and gains: one trace
        ps = sample_params(jax.random.PRNGKey(seed), n=2)
        ev.evaluate(model_based_from_params(ps, f_max=2.0 + 0.1 * seed), ps,
                    jax.random.PRNGKey(seed), duration=5.0, batched_controller=True)
