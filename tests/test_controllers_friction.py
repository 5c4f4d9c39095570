"""Friction feed-forward (Sec. 2.2, Fig. 2)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpole.controllers import (
    friction_feedforward,
    lqr_gain,
    make_constant,
    make_friction_compensation,
    make_lqr,
)
from jaxpole.params import CartPoleParams, xi
from jaxpole.simulate import simulate

KEY = jax.random.PRNGKey(0)


def test_feedforward_values():
    fc, k = 2.04, 4.26
    # moving: the sliding friction of Eq. (5), whatever the command
    for u in (-3.0, 0.0, 1.0):
        assert float(friction_feedforward(u, 0.3, fc, k)) == pytest.approx(fc + k * 0.3)
        assert float(friction_feedforward(u, -0.2, fc, k)) == pytest.approx(-fc - 0.852)
    # at rest: breakaway in the direction of the command (not sgn(0) = 0)
    assert float(friction_feedforward(0.5, 0.0, fc, k)) == pytest.approx(fc)
    assert float(friction_feedforward(-0.5, 0.0, fc, k)) == pytest.approx(-fc)
    assert float(friction_feedforward(0.0, 0.0, fc, k)) == 0.0
    # ramp over |u| < u_rest, and a rest band |v| <= v_rest
    assert float(friction_feedforward(0.25, 0.0, fc, k, u_rest=0.5)) == pytest.approx(
        fc / 2)
    ff = friction_feedforward(1.0, -0.005, fc, k, v_rest=0.01)
    assert float(ff) == pytest.approx(fc - k * 0.005)


def test_wraps_any_controller_and_keeps_period():
    inner = make_constant(1.0).replace(period=0.02)
    c = make_friction_compensation(inner, 2.0, 3.0)
    assert c.period == 0.02
    f, _ = c.act(c.init(KEY), jnp.array([0.0, 0.1, np.pi, 0.0]), KEY)
    assert float(f) == pytest.approx(1.0 + 2.0 + 0.3)


def test_compensated_plant_behaves_frictionless(x64):
    # LQR with exact feed-forward on the stick-slip plant follows the frictionless
    # closed loop; without it the Coulomb friction (2 N) stalls the cart and it drifts.
    p = CartPoleParams()
    K = lqr_gain(xi(p), gravity=p.gravity)
    lqr = make_lqr(K)
    s0 = jnp.array([0.05, 0.0, 0.05, 0.0])
    ref = simulate(p, lqr, s0, KEY, n_steps=1000, friction="none").states
    comp = make_friction_compensation(lqr, p.coulomb_friction, p.viscous_friction)
    got = simulate(p, comp, s0, KEY, n_steps=1000, friction="exact").states
    np.testing.assert_allclose(got, ref, atol=5e-3)  # first steps: breakaway
    bare = simulate(p, lqr, s0, KEY, n_steps=1000, friction="exact").states
    assert np.abs(np.asarray(bare - ref)).max() > 0.05


@pytest.mark.parametrize("arg", ["coulomb", "viscous", "v_rest", "u_rest"])
def test_bad_inputs(arg):
    kw = dict(coulomb=1.0, viscous=1.0)
    kw[arg] = -1.0
    c = make_constant(0.0)
    with pytest.raises(ValueError, match=arg):
        make_friction_compensation(c, kw.pop("coulomb"), kw.pop("viscous"), **kw)
    with pytest.raises(TypeError, match="controller"):
        make_friction_compensation("lqr", 1.0, 1.0)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_traced_invalid_friction_model_commands_nan(dtype):
    with jax.enable_x64(dtype == "float64"):
        obs = jnp.asarray([0.0, 0.3, 0.1, 0.0], dtype)

        @jax.jit
        def force(coulomb, viscous):
            c = make_friction_compensation(make_constant(1.0), coulomb, viscous)
            return c.act((), obs, KEY)[0]

        one = jnp.ones((), dtype)
        assert float(force(2.0 * one, 4.0 * one)) == pytest.approx(1 + 2 + 4 * 0.3)
        assert np.isnan(float(force(-2.0 * one, 4.0 * one)))
        assert np.isnan(float(force(2.0 * one, jnp.nan * one)))
