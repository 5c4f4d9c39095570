"""Tests of the hard switch (Remark 4) between swing-up and balance controllers."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpole.controller import Controller
from jaxpole.controllers.base import make_constant, make_linear_feedback
from jaxpole.controllers.switching import SwitchingState, make_switching

KEY = jax.random.PRNGKey(0)


def _obs(theta, theta_dot=0.0):
    return jnp.array([0.01, -0.02, theta, theta_dot])


def _pair(threshold=0.17, latch=False):
    sw, bal = make_constant(-1.0), make_constant(1.0)
    return make_switching(sw, bal, threshold, latch=latch)


def test_branch_selection_by_wrapped_angle():
    c = _pair()
    cs = c.init(KEY)
    for theta, expect in [(0.0, 1.0), (0.169, 1.0), (-0.169, 1.0), (0.171, -1.0),
                          (-0.171, -1.0), (np.pi, -1.0), (2 * np.pi + 0.1, 1.0),
                          (-2 * np.pi - 0.1, 1.0), (2 * np.pi - 0.1, 1.0)]:
        f, new = c.act(cs, _obs(theta), KEY)
        assert float(f) == expect, theta
        assert bool(new.balancing) == (expect == 1.0)


def test_continuous_in_theta_wrapping():
    # theta and theta - 2 pi (and + 2 pi) act the same, with a real feedback law.
    K = jnp.array([-4.4721, -6.3036, -49.6229, -10.8670])
    c = make_switching(make_constant(2.5), make_linear_feedback(K))
    cs = c.init(KEY)
    for theta in np.linspace(-0.16, 0.16, 9):
        fa, _ = c.act(cs, _obs(theta, 0.3), KEY)
        np.testing.assert_allclose(fa, -jnp.dot(K, _obs(theta, 0.3)), rtol=1e-6)
        # the switch decision is the same for theta and theta -+ 2 pi
        for shifted in (theta - 2 * np.pi, theta + 2 * np.pi):
            assert bool(c.act(cs, _obs(shifted, 0.3), KEY)[1].balancing)
    for theta in (0.2, 1.0, 3.1, -3.1):
        fa, _ = c.act(cs, _obs(theta), KEY)
        fb, _ = c.act(cs, _obs(theta - 2 * np.pi), KEY)
        assert float(fa) == float(fb) == 2.5


def test_latch_keeps_balance():
    c = _pair(latch=True)
    cs = c.init(KEY)
    f, cs = c.act(cs, _obs(0.05), KEY)
    assert float(f) == 1.0
    f, cs = c.act(cs, _obs(1.0), KEY)
    assert float(f) == 1.0 and bool(cs.balancing)
    c2 = _pair(latch=False)
    cs2 = c2.act(c2.init(KEY), _obs(0.05), KEY)[1]
    assert float(c2.act(cs2, _obs(1.0), KEY)[0]) == -1.0


def test_release_hysteresis_hands_back_only_past_the_release_angle():
    sw, bal = make_constant(-1.0), make_constant(1.0)
    c = make_switching(sw, bal, 0.17, release=0.35)
    # (angle, expected force): enters at 0.1, keeps balancing up to 0.35, hands back
    # at 0.36, and does not re-engage at 0.3 (outside the 0.17 entry threshold).
    path = [(0.5, -1.0), (0.3, -1.0), (0.1, 1.0), (0.3, 1.0), (-0.34, 1.0),
            (0.36, -1.0), (0.3, -1.0), (-0.16, 1.0), (2 * np.pi - 0.3, 1.0)]
    cs = c.init(KEY)
    for theta, expect in path:
        f, cs = c.act(cs, _obs(theta), KEY)
        assert float(f) == expect, theta
        assert bool(cs.balancing) == (expect == 1.0)
    # release = threshold (the default) is the memoryless switch, state by state.
    memoryless, same = _pair(), make_switching(sw, bal, 0.17, release=0.17)
    cs1, cs2 = memoryless.init(KEY), same.init(KEY)
    for theta, _ in path:
        f1, cs1 = memoryless.act(cs1, _obs(theta), KEY)
        f2, cs2 = same.act(cs2, _obs(theta), KEY)
        assert float(f1) == float(f2) and bool(cs1.balancing) == bool(cs2.balancing)


def _counter(step):
    def init(data, key):
        return jnp.zeros((), jnp.int32)

    def act(data, cs, obs, key):
        return data + 0.0 * obs[0], cs + step

    return Controller(data=jnp.asarray(float(step)), init_fn=init, act_fn=act)


def test_only_active_state_advances():
    c = make_switching(_counter(1), _counter(10))
    cs = c.init(KEY)
    assert isinstance(cs, SwitchingState)
    for theta in (3.0, 3.0, 0.0, 2.0):
        _, cs = c.act(cs, _obs(theta), KEY)
    assert int(cs.swing_up) == 3 and int(cs.balance) == 10


def test_batch_of_switching_controllers_vmaps_like_a_loop():
    base = jnp.array([-1.0, -2.0, -30.0, -5.0])
    gains = jnp.stack([base * s for s in (1.0, 1.5, 2.0)])
    thr = jnp.array([0.1, 0.2, 0.3])

    def build(g, t):
        return make_switching(make_constant(0.7), make_linear_feedback(g), t)

    batch = jax.vmap(build)(gains, thr)
    obs = jnp.stack([_obs(0.15, 0.2)] * 3)
    states = jax.vmap(lambda c: c.init(KEY))(batch)
    forces, _ = jax.vmap(lambda c, s, o: c.act(s, o, KEY))(batch, states, obs)
    loop = [build(gains[i], float(thr[i])) for i in range(3)]
    expect = [float(c.act(c.init(KEY), obs[i], KEY)[0]) for i, c in enumerate(loop)]
    np.testing.assert_allclose(forces, expect, rtol=1e-6)
    assert float(forces[0]) == pytest.approx(0.7)  # 0.15 > 0.1: swing-up branch


def test_jit_equals_eager_and_no_retrace():
    @jax.jit
    @chex.assert_max_traces(n=1)
    def act(c, o):
        return c.act(c.init(KEY), o, KEY)[0]

    sw, bal = make_constant(-1.0), make_constant(1.0)
    for thr in (0.17, 0.3):  # new switching objects, same structure: no retrace
        c = make_switching(sw, bal, thr)
        for theta in (0.0, 0.25, 3.0):
            assert float(act(c, _obs(theta))) == float(c.act(c.init(KEY), _obs(theta),
                                                              KEY)[0])


def test_bad_inputs():
    sw, bal = make_constant(1.0), make_constant(0.0)
    with pytest.raises(ValueError, match="threshold"):
        make_switching(sw, bal, 0.0)
    with pytest.raises(ValueError, match="threshold"):
        make_switching(sw, bal, float("nan"))
    with pytest.raises(ValueError, match="threshold"):
        make_switching(sw, bal, 4.0)
    with pytest.raises(TypeError, match="balance"):
        make_switching(sw, "lqr")
    with pytest.raises(TypeError, match="latch"):
        make_switching(sw, bal, latch=1)
    for bad in (0.1, np.inf, 4.0):
        with pytest.raises(ValueError, match="release"):
            make_switching(sw, bal, 0.17, release=bad)
    slow = sw.replace(period=0.02)
    with pytest.raises(ValueError, match="period"):
        make_switching(slow, bal)
    ok = make_switching(slow, bal.replace(period=0.02))
    assert ok.period == 0.02


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_traced_invalid_threshold_commands_nan(dtype):
    with jax.enable_x64(dtype == "float64"):
        @jax.jit
        def force(threshold, release):
            c = make_switching(make_constant(-1.0), make_constant(1.0), threshold,
                               release=release)
            return c.act(c.init(KEY), _obs(0.1), KEY)[0]

        one = jnp.ones((), dtype)
        assert float(force(0.17 * one, 0.17 * one)) == 1.0
        assert float(force(np.pi * one, np.pi * one)) == 1.0  # the bound is allowed
        for thr, rel in ((-0.17, 0.17), (0.0, 0.0), (4.0, 4.0), (0.3, 0.2),
                         (np.nan, np.nan)):
            assert np.isnan(float(force(thr * one, rel * one))), (thr, rel)
