"""Energy swing-up (Sec. 3.1): pseudo-energy, Eq. (29), the pump law, log barriers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpole.controllers import barrier, make_swing_up, pseudo_energy_xi, swing_up_force
from jaxpole.controllers.swing_up import BARRIER_EPS
from jaxpole.dynamics import pseudo_energy
from jaxpole.params import CartPoleParams, xi
from jaxpole.simulate import simulate

P = CartPoleParams()
HANG = np.array([0.0, 0.0, np.pi, 0.0])
KEY = jax.random.PRNGKey(0)


def _eq29(p, state, force):
    # dE_p/dt = -ml F th_d cos(th) / (M+m)   (Eq. 29), hand-written here
    ml, Mm = p.pole_mass * p.pole_com, p.cart_mass + p.pole_mass
    return -ml * force * state[..., 3] * np.cos(state[..., 2]) / Mm


def test_pseudo_energy_from_xi_matches_dynamics(x64):
    rng = np.random.default_rng(0)
    s = jnp.asarray(rng.normal(size=(20, 4)) * [0.1, 1, 3, 5])
    e1 = pseudo_energy(P, s)
    e2 = pseudo_energy_xi(xi(P), P.gravity, s[:, 2], s[:, 3])
    np.testing.assert_allclose(e2, e1, rtol=1e-12)
    ml_g = 0.12 * 0.22 * 9.81
    assert float(pseudo_energy_xi(xi(P), 9.81, jnp.pi, 0.0)) == pytest.approx(-2 * ml_g)
    assert float(pseudo_energy_xi(xi(P), 9.81, 0.0, 0.0)) == 0.0


@pytest.mark.parametrize("barriers", [False, True])
def test_dEp_dt_along_trajectory_is_eq29(x64, barriers):
    # frictionless plant (Eq. 29 takes F as the net force), small step, swing-up law
    c = make_swing_up(xi(P), f_max=2.0, gravity=P.gravity, barriers=barriers)
    dt = 1e-3
    r = simulate(P, c, jnp.asarray(HANG), jax.random.PRNGKey(0), n_steps=3000, dt=dt,
                 friction="none")
    s, F = np.asarray(r.states), np.asarray(r.forces)
    E = np.asarray(pseudo_energy(P, r.states))
    lhs = np.diff(E) / dt
    rhs = 0.5 * (_eq29(P, s[:-1], F) + _eq29(P, s[1:], F))  # trapezoid over the step
    scale = np.abs(rhs).max()
    assert scale > 0.1
    np.testing.assert_allclose(lhs, rhs, atol=2e-4 * scale)


def test_swing_up_law_increases_pseudo_energy(x64):
    c = make_swing_up(xi(P), f_max=2.0, gravity=P.gravity, barriers=False)
    r = simulate(P, c, jnp.asarray(HANG), jax.random.PRNGKey(0), n_steps=5000, dt=1e-3,
                 friction="none")
    E = np.asarray(pseudo_energy(P, r.states))
    e0 = -2 * 0.12 * 0.22 * 9.81
    assert E[0] == pytest.approx(e0)
    # monotone up to the zero-order-hold error of a sign flip inside a step
    assert np.diff(E).min() > -1e-4 * abs(e0)
    # pumped up to E_p = 0 (in 4.5 s at F_max = 2 N), then the pump switches off
    assert abs(E[-1]) < 1e-3 * abs(e0)
    assert np.ptp(E[-500:]) < 1e-6 * abs(e0)
    # and the instantaneous rate of Eq. (29) under the law is >= 0 everywhere
    rng = np.random.default_rng(1)
    states = rng.normal(size=(200, 4)) * [0.05, 0.5, 3.0, 6.0]
    f = jax.vmap(lambda o: swing_up_force(c.data, o, barriers=False))(
        jnp.asarray(states))
    rate = _eq29(P, states, np.asarray(f))
    e = np.asarray(pseudo_energy(P, jnp.asarray(states)))
    assert np.all(rate[e < 0] >= 0)
    assert np.all(np.asarray(f)[e >= 0] == 0)


def test_starts_from_rest():
    # sgn(0) = +1: the hanging pole at rest gets -F_max (Eq. 30 would give 0)
    c = make_swing_up(xi(P), f_max=2.5, barriers=False)
    f, _ = c.act(c.init(jax.random.PRNGKey(0)), HANG, jax.random.PRNGKey(1))
    assert float(f) == -2.5


def test_barrier_limits_centre_and_formula():
    assert float(barrier(0.0, 3.0, 0.2)) == 0.0
    for sign in (1.0, -1.0):
        vals = [float(barrier(sign * 0.2 * (1 - e), 3.0, 0.2)) for e in
                (1e-1, 1e-2, 1e-3, 1e-4, 1e-5)]
        # -> -sign * inf: monotone, opposite to the displacement, unbounded
        assert all(np.sign(v) == -sign for v in vals)
        assert all(abs(b) > abs(a) for a, b in zip(vals, vals[1:], strict=False))
        assert abs(vals[-1]) > 3.0 * 11  # 3 * |log 1e-5| = 34.5
        # at/beyond the limit: large but finite (clipped at 1 - BARRIER_EPS)
        at = float(barrier(sign * 0.2, 3.0, 0.2))
        assert np.isfinite(at) and at == pytest.approx(
            -sign * 3.0 * -np.log(BARRIER_EPS), rel=1e-2)
        assert float(barrier(sign * 0.5, 3.0, 0.2)) == pytest.approx(at)
    x = np.linspace(-0.19, 0.19, 11)
    ref = 2.0 * np.sign(x) * np.log(1 - np.abs(x) / 0.2)
    np.testing.assert_allclose(barrier(jnp.asarray(x), 2.0, 0.2), ref, rtol=1e-5,
                               atol=1e-7)
    # small |x|: ~ -k x / x_max (vanishes linearly at the centre)
    assert float(barrier(1e-4, 2.0, 0.2)) == pytest.approx(-2.0 * 1e-4 / 0.2, rel=1e-3)


def test_barriers_added_to_pump():
    c = make_swing_up(xi(P), f_max=2.0, k_x=4.0, x_max=0.2, k_v=1.0, v_max=2.0)
    obs = jnp.array([0.1, 0.5, 2.0, 1.0])
    f = swing_up_force(c.data, obs)
    pump = -np.sign(1.0 * np.cos(2.0)) * 2.0
    ref = pump + 4 * np.log(1 - 0.5) + 1 * np.log(1 - 0.25)
    assert float(f) == pytest.approx(ref, rel=1e-5)
    # literal Eq. (33): no barriers once E_p >= 0; default keeps them
    full = jnp.array([0.1, 0.5, 0.0, 0.0])  # E_p = 0
    assert float(swing_up_force(c.data, full, barriers_always=False)) == 0.0
    assert float(swing_up_force(c.data, full)) == pytest.approx(
        4 * np.log(0.5) + np.log(0.75), rel=1e-5)


def test_theta_wrapping_invariance():
    c = make_swing_up(xi(P), f_max=2.0)
    obs = jnp.array([0.05, -0.2, 2.5, -3.0])
    f1 = swing_up_force(c.data, obs)
    f2 = swing_up_force(c.data, obs.at[2].add(-2 * np.pi))
    assert float(f1) == pytest.approx(float(f2), rel=1e-5)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(f_max=0.0), "f_max = 0.0"),
        (dict(f_max=-1.0), "f_max"),
        (dict(f_max=7.0, force_limit=6.0), "above the force bound"),
        (dict(x_max=0.0), "x_max = 0.0"),
        (dict(x_max=-0.2), "x_max"),
        (dict(v_max=0.0), "v_max"),
        (dict(k_x=-1.0), "k_x"),
        (dict(k_v=float("nan")), "k_v"),
        (dict(gravity=-9.81), "gravity"),
    ],
)
def test_bad_inputs(kwargs, match):
    kw = dict(f_max=2.0)
    kw.update(kwargs)
    with pytest.raises(ValueError, match=match):
        make_swing_up(xi(P), **kw)
    with pytest.raises(ValueError, match="xi"):
        make_swing_up(jnp.ones(4), f_max=2.0)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_traced_invalid_data_command_nan(dtype):
    # under jit the Python checks of test_bad_inputs cannot run: NaN, flagged
    with jax.enable_x64(dtype == "float64"):
        good = dict(xi=xi(P), f_max=2.0, x_max=0.2, v_max=1.0, k_x=0.25, k_v=3.0,
                    gravity=9.81)

        @jax.jit
        def force(kw):
            c = make_swing_up(kw.pop("xi"), **kw)
            return c.act((), jnp.asarray([0.05, 0.1, 3.0, 0.5], dtype), KEY)[0]

        kw = {k: jnp.asarray(v, dtype) for k, v in good.items()}
        eager = make_swing_up(xi(P), **{k: v for k, v in good.items() if k != "xi"})
        want = eager.act((), jnp.asarray([0.05, 0.1, 3.0, 0.5], dtype), KEY)[0]
        np.testing.assert_allclose(force(dict(kw)), want, rtol=1e-6)
        for name, value in (("f_max", -2.0), ("x_max", 0.0), ("v_max", -1.0),
                            ("k_x", -0.1), ("k_v", np.nan), ("gravity", -9.81),
                            ("xi", [1.18, -0.0264, 0.007744])):
            bad = dict(kw, **{name: jnp.asarray(value, dtype)})
            assert np.isnan(float(force(bad))), name
