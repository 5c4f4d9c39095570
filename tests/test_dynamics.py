
import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from jax.test_util import check_grads

from jaxpole import dynamics
from jaxpole.dynamics import (
    derivative,
    horizontal_momentum,
    pseudo_energy,
    pseudo_inertia,
    total_energy,
    wrap_angle,
)
from jaxpole.params import CartPoleParams, sample_params
from jaxpole.testing.numpy_plant import derivative as np_derivative

MODES = ["none", "smooth", "exact"]


def _random_states(rng, n):
    return np.stack(
        [
            rng.uniform(-0.2, 0.2, n),
            rng.uniform(-2.0, 2.0, n),
            rng.uniform(-np.pi, np.pi, n),
            rng.uniform(-10.0, 10.0, n),
        ],
        axis=1,
    )


@pytest.mark.parametrize("friction", MODES)
def test_derivative_matches_independent_numpy_eq4(x64, friction):
    rng = np.random.default_rng(0)
    plants = sample_params(jax.random.key(1), n=20)
    states = _random_states(rng, 20)
    forces = rng.uniform(-6, 6, 20)
    for i in range(20):
        p = jax.tree_util.tree_map(lambda v, i=i: v[i], plants)
        got = derivative(p, states[i], forces[i], friction=friction)
        want = np_derivative(
            {k: float(v) for k, v in p.asdict().items()}, states[i], forces[i], friction
        )
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_exact_friction_stick_branch_matches_numpy(x64):
    p = CartPoleParams()
    pd = {k: float(v) for k, v in p.asdict().items()}
    for state, force in [
        ([0.0, 0.0, np.pi, 0.0], 1.5),  # hanging, F < Fc: sticks
        ([0.0, 0.0, np.pi, 0.0], 3.0),  # hanging, F > Fc: breaks away
        ([0.1, 0.0, 2.5, 3.0], 0.5),  # swinging pole loads the cart
        ([0.1, 0.0, 0.3, -4.0], -1.0),
    ]:
        got = derivative(p, jnp.array(state), force, friction="exact")
        np.testing.assert_allclose(
            got, np_derivative(pd, state, force, "exact"), atol=1e-12
        )


def test_hand_calculation_upright_at_rest(x64):
    # theta = 0, at rest, F = 1 N, no friction: Eq. (34) exactly,
    # x_dd = (J+ml^2) F / Xi, th_dd = -ml F / Xi, Xi = (J+ml^2)(M+m) - (ml)^2.
    p = CartPoleParams()
    a, b, d = 1.18, 0.0264, 0.007744
    xi_ = a * d - b * b
    got = derivative(p, jnp.zeros(4), 1.0, friction="none")
    np.testing.assert_allclose(got, [0.0, d / xi_, 0.0, -b / xi_], rtol=1e-12)


@settings(max_examples=30, deadline=None)
@given(
    st.floats(-0.2, 0.2),
    st.floats(-2, 2),
    st.floats(-4, 4),
    st.floats(-10, 10),
    st.floats(-6, 6),
    st.sampled_from(MODES),
)
def test_mirror_symmetry(x, xd, th, thd, force, friction):
    with jax.enable_x64(True):
        p = CartPoleParams()
        s = jnp.array([x, xd, th, thd])
        a = derivative(p, s, force, friction=friction)
        b = derivative(p, -s, -force, friction=friction)
        np.testing.assert_allclose(a, -b, rtol=1e-12, atol=1e-12)


def test_energy_rate_equals_power_of_external_force(x64):
    # dE/dt = (F - F_f) x_dot along the dynamics (work-energy theorem).
    p = CartPoleParams()
    rng = np.random.default_rng(2)
    for s in _random_states(rng, 10):
        s = jnp.asarray(s)
        for friction in ("none", "smooth"):
            d = derivative(p, s, 2.0, friction=friction)
            e_dot = jnp.dot(jax.grad(lambda q: total_energy(p, q))(s), d)
            ff = dynamics.friction_force(p, s[1], friction=friction)
            np.testing.assert_allclose(e_dot, (2.0 - ff) * s[1], rtol=1e-10, atol=1e-10)


def test_pseudo_energy_rate_is_eq29(x64):
    # Eq. (29): dE_p/dt = -ml F th_d cos(th) / (M+m) along the frictionless dynamics.
    p = CartPoleParams()
    rng = np.random.default_rng(3)
    for s in _random_states(rng, 10):
        s = jnp.asarray(s)
        d = derivative(p, s, 3.0, friction="none")
        rate = jnp.dot(jax.grad(lambda q: pseudo_energy(p, q))(s), d)
        want = -0.0264 * 3.0 * s[3] * jnp.cos(s[2]) / 1.18
        np.testing.assert_allclose(rate, want, rtol=1e-9, atol=1e-12)


def test_pseudo_energy_reference_values(x64):
    p = CartPoleParams()
    mgl = 0.12 * 9.81 * 0.22
    assert float(pseudo_energy(p, jnp.array([0.0, 0.0, jnp.pi, 0.0]))) == pytest.approx(
        -2 * mgl
    )
    assert float(pseudo_energy(p, jnp.zeros(4))) == pytest.approx(0.0)
    # Delta of Eq. (27) at theta = pi/2 is J + ml^2 (no coupling)
    assert float(pseudo_inertia(p, jnp.pi / 2)) == pytest.approx(0.007744)


def test_momentum_and_energy_definitions(x64):
    p = CartPoleParams()
    s = jnp.array([0.0, 1.0, 0.0, 2.0])
    # T = 1/2 1.18 + 1/2 0.007744 * 4 + 0.0264 * 2 ; V = mgl
    t = 0.5 * 1.18 + 0.5 * 0.007744 * 4 + 0.0264 * 2
    assert float(total_energy(p, s)) == pytest.approx(t + 0.12 * 9.81 * 0.22)
    assert float(horizontal_momentum(p, s)) == pytest.approx(1.18 + 0.0264 * 2)


def test_wrap_angle():
    np.testing.assert_allclose(
        wrap_angle(jnp.array([0.0, 2 * np.pi, -3.5, 3.5])),
        [0.0, 0.0, -3.5 + 2 * np.pi, 3.5 - 2 * np.pi],
        atol=1e-6,
    )


def test_jit_equals_eager_vmap_equals_loop(x64):
    plants = sample_params(jax.random.key(0), n=8)
    states = jnp.asarray(_random_states(np.random.default_rng(4), 8))
    forces = jnp.linspace(-5, 5, 8)
    for friction in MODES:
        f = lambda p, s, u, fr=friction: derivative(p, s, u, friction=fr)  # noqa: E731
        batched = jax.vmap(f)(plants, states, forces)
        jitted = jax.jit(jax.vmap(f))(plants, states, forces)
        loop = jnp.stack(
            [
                f(
                    jax.tree_util.tree_map(lambda v, i=i: v[i], plants),
                    states[i],
                    forces[i],
                )
                for i in range(8)
            ]
        )
        np.testing.assert_allclose(batched, loop, rtol=1e-13)
        np.testing.assert_allclose(jitted, loop, rtol=1e-13)


def test_grad_equals_finite_differences(x64):
    s = jnp.array([0.05, 0.3, 2.0, -1.0])

    def f(cart_mass, pole_com, k, state, force):
        p = CartPoleParams(cart_mass=cart_mass, pole_com=pole_com, viscous_friction=k)
        return derivative(p, state, force, friction="smooth", smoothing=0.5)

    check_grads(f, (1.06, 0.22, 4.26, s, 1.5), order=2, modes=("fwd", "rev"), eps=1e-6)


def test_no_retracing_for_new_parameter_values():
    @jax.jit
    @chex.assert_max_traces(n=1)
    def f(p, s):
        return derivative(p, s, 1.0, friction="exact")

    chex.clear_trace_counter()
    s = jnp.array([0.0, 0.1, 0.5, 0.0])
    for m in (1.0, 1.2, 1.5):
        f(CartPoleParams(cart_mass=m), s).block_until_ready()


def test_bad_inputs():
    p = CartPoleParams()
    with pytest.raises(ValueError, match="friction must be one of"):
        derivative(p, jnp.zeros(4), 0.0, friction="coulomb")
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 4\)"):
        derivative(p, jnp.zeros(3), 0.0)
    with pytest.raises(ValueError, match="jax.vmap"):
        derivative(p, jnp.zeros((2, 4)), 0.0)


def _sincos_ulp(dtype: str, limit: float) -> tuple[float, float]:
    """The largest error of `dynamics.sincos` against NumPy's (glibc's, < 1 ulp) in
    float64, in ulp and absolute, on random angles in ``[-limit, limit]``, multiples
    of pi/2 and their neighbours."""
    with jax.enable_x64(dtype == "float64"):
        rng = np.random.default_rng(0)
        quarter = np.floor(np.linspace(-limit, limit, 8001) / (np.pi / 2)) * (np.pi / 2)
        x = np.concatenate([
            rng.uniform(-7.0, 7.0, 50_000),
            rng.uniform(-limit, limit, 50_000),
            quarter,
            np.nextafter(quarter, np.inf),
            [0.0, -0.0, 1e-30, -1e-8, limit],
        ]).astype(dtype)
        s, c = jax.jit(dynamics.sincos)(x)
        assert s.dtype == c.dtype == jnp.dtype(dtype)
        x64 = x.astype(np.float64)
        got = np.asarray(jnp.concatenate([s, c]), np.float64)
        want = np.concatenate([np.sin(x64), np.cos(x64)])
        ulp = np.spacing(np.abs(want).astype(dtype)).astype(np.float64)
        err = np.abs(got - want)
        return float(np.max(err / ulp)), float(np.max(err))


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_sincos_within_a_few_ulp_of_numpy(dtype):
    """Within 3 ulp and 1 eps for |theta| <= 4096 pi/2 rad in either dtype, whether
    or not XLA fuses the range reduction's multiply-adds (the suite runs with most
    optimisations off: tests/conftest.py)."""
    ulp, absolute = _sincos_ulp(dtype, 4096 * np.pi / 2 - 1.0)
    assert ulp <= 3.0 and absolute <= np.finfo(dtype).eps
    with jax.enable_x64(dtype == "float64"):
        bad = jnp.array([np.inf, -np.inf, np.nan], dtype)
        assert np.all(np.isnan(np.asarray(dynamics.sincos(bad))))


@pytest.mark.default_compile
@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_sincos_within_a_few_ulp_to_1e5_rad_fully_optimised(dtype):
    """The docstring's 1e5 rad bound, under XLA's default optimisations (which fuse
    the reduction's multiply-adds)."""
    ulp, absolute = _sincos_ulp(dtype, 1e5)
    assert ulp <= 3.0 and absolute <= np.finfo(dtype).eps


def test_sincos_vmap_and_exact_derivative(x64):
    x = jnp.linspace(-20.0, 20.0, 101)
    s, c = jax.vmap(dynamics.sincos)(x)
    np.testing.assert_allclose(s, np.sin(np.asarray(x)), atol=1e-15)
    ds = jax.vmap(jax.grad(lambda t: dynamics.sincos(t)[0]))(x)
    dc = jax.vmap(jax.grad(lambda t: dynamics.sincos(t)[1]))(x)
    np.testing.assert_array_equal(ds, c)
    np.testing.assert_array_equal(dc, -s)
    check_grads(lambda t: jnp.sum(jnp.stack(dynamics.sincos(t))), (x,), order=2)
