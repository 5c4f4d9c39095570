"""LQR balancing (Sec. 3.2): Eq. (34), the paper's gain, the pure-JAX Riccati path."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from jaxpole.controllers import linearize, lqr_gain, lqr_gain_jax, make_lqr, solve_care
from jaxpole.controllers.lqr import _linearize_np, closed_loop_eigenvalues
from jaxpole.dynamics import derivative
from jaxpole.params import CartPoleParams, xi

K_PAPER = np.array([-4.4721, -6.3036, -49.6229, -10.8670])
XI_NOMINAL = np.array([1.18, 0.0264, 0.007744])
XI_IDENTIFIED = np.array([1.1796, 0.0261, 0.0075])
Q_PAPER = np.diag([20.0, 5.0, 100.0, 50.0])


def test_paper_gain_from_nominal_plant():
    # Sec. 5.2: K printed in the paper = nominal Table-3 plant, uniform pole, g = 9.8
    K = lqr_gain(XI_NOMINAL, Q_PAPER, 1.0, gravity=9.8)
    np.testing.assert_allclose(K, K_PAPER, rtol=1e-5)
    # the closed loop of the linearisation is stable (eigenvalues by hand-free NumPy)
    A, B = _linearize_np(XI_NOMINAL, 9.8)
    assert np.all(np.linalg.eigvals(A - B @ K.reshape(1, 4)).real < -0.5)
    # the default weights are the paper's
    np.testing.assert_allclose(lqr_gain(XI_NOMINAL, gravity=9.8), K, rtol=1e-12)
    # the nominal xi is xi(CartPoleParams())
    np.testing.assert_allclose(xi(CartPoleParams()), XI_NOMINAL, rtol=1e-6)


def test_identified_xi_gain_within_0p8_percent():
    K = lqr_gain(XI_IDENTIFIED, gravity=9.8)
    rel = np.abs(K / K_PAPER - 1)
    assert rel.max() < 0.008
    assert rel.max() > 1e-3  # and it is genuinely different (not the same K)


def test_paper_gain_jax_path(x64):
    K = lqr_gain(XI_NOMINAL, gravity=9.8, solver="jax")
    np.testing.assert_allclose(K, K_PAPER, rtol=1e-5)


def test_float32_jax_path_close():
    K = lqr_gain_jax(jnp.asarray(XI_NOMINAL, jnp.float32), gravity=9.8)
    assert K.dtype == jnp.float32
    np.testing.assert_allclose(K, K_PAPER, rtol=1e-4)


def test_linearisation_is_the_jacobian_of_eq4(x64):
    # independent reference: differentiate the nonlinear dynamics at upright
    p = CartPoleParams(gravity=9.8)
    s0, f0 = jnp.zeros(4), 0.0
    A_ref = jax.jacfwd(lambda s: derivative(p, s, f0, friction="none"))(s0)
    B_ref = jax.jacfwd(lambda f: derivative(p, s0, f, friction="none"))(f0)
    A, B = linearize(xi(p), 9.8)
    np.testing.assert_allclose(A, A_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(B[:, 0], B_ref, rtol=1e-12, atol=1e-12)
    A2, B2 = _linearize_np(xi(p), 9.8)
    np.testing.assert_allclose(A2, A, rtol=1e-14)
    np.testing.assert_allclose(B2, B, rtol=1e-14)
    # hand values: Xi = 0.007744 * 1.18 - 0.0264^2 = 0.00844096
    big_xi = 0.007744 * 1.18 - 0.0264**2
    assert float(B[3, 0]) == pytest.approx(-0.0264 / big_xi)
    assert float(A[3, 2]) == pytest.approx(1.18 * 0.0264 * 9.8 / big_xi)


def _random_model(rng):
    M = rng.uniform(0.5, 2.0)
    m = rng.uniform(0.05, 0.5)
    l = rng.uniform(0.1, 0.5)
    J = m * l**2 * rng.uniform(0.05, 1.0)
    x = np.array([M + m, m * l, J + m * l**2])
    L = rng.normal(size=(4, 4))
    Q = L @ L.T + np.diag(rng.uniform(0.1, 10.0, 4))
    R = rng.uniform(0.1, 10.0)
    g = rng.uniform(5.0, 15.0)
    return x, Q, R, g


def test_jax_path_agrees_with_python_control(x64):
    rng = np.random.default_rng(0)
    for _ in range(12):
        x, Q, R, g = _random_model(rng)
        K_ref = lqr_gain(x, Q, R, g)
        K = lqr_gain_jax(x, Q, R, g)
        np.testing.assert_allclose(K, K_ref, rtol=1e-6, atol=1e-9 * np.abs(K_ref).max())
        # closed loop of the linearisation is stable; Riccati residual ~ 0
        assert np.all(closed_loop_eigenvalues(x, K, g).real < 0)
        A, B = linearize(x, g)
        P = solve_care(A, B, Q, jnp.array([[R]]))
        res = Q + A.T @ P + P @ A - P @ B @ B.T @ P / R
        assert float(jnp.abs(res).max()) < 1e-8 * float(jnp.abs(P).max())
        np.testing.assert_allclose(P, P.T, atol=1e-12)


def test_batched_gains_vmap_equals_loop_and_jit(x64):
    rng = np.random.default_rng(1)
    xs = np.stack([_random_model(rng)[0] for _ in range(4)])
    Kb = lqr_gain_jax(xs, gravity=9.81)
    assert Kb.shape == (4, 4)
    loop = np.stack([lqr_gain(x) for x in xs])
    np.testing.assert_allclose(Kb, loop, rtol=1e-6)
    np.testing.assert_allclose(lqr_gain(xs), loop, rtol=1e-12)  # control, batched
    jitted = jax.jit(jax.vmap(lambda v: lqr_gain_jax(v)))(jnp.asarray(xs))
    np.testing.assert_allclose(jitted, Kb, rtol=1e-10)


def test_no_retrace():
    @jax.jit
    @chex.assert_max_traces(n=1)
    def gain(v):
        return lqr_gain_jax(v)

    for v in (XI_NOMINAL, XI_IDENTIFIED, XI_NOMINAL * 1.1):
        gain(jnp.asarray(v, jnp.float32))


def test_grad_matches_finite_differences(x64):
    x0 = jnp.asarray(XI_NOMINAL)

    def f(v, g, r):
        w = jnp.array([1.0, -2.0, 0.5, 3.0])
        return jnp.sum(lqr_gain_jax(v, R=r, gravity=g) * w)

    check_grads(f, (x0, 9.81, 1.3), order=1, modes=["rev"], eps=1e-6,
                rtol=1e-5)


def test_make_lqr_wraps_theta():
    K = jnp.asarray(K_PAPER, jnp.float32)
    c = make_lqr(K)
    key = jax.random.PRNGKey(0)
    obs = jnp.array([0.02, -0.1, 0.05, 0.3])
    f1, _ = c.act(c.init(key), obs, key)
    f2, _ = c.act(c.init(key), obs.at[2].add(-2 * np.pi), key)
    np.testing.assert_allclose(f1, -K @ obs, rtol=1e-6)
    np.testing.assert_allclose(f2, f1, rtol=1e-4)
    with pytest.raises(ValueError, match="gain"):
        make_lqr(jnp.ones(3))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(Q=-np.eye(4)), "Q must be positive semi-definite"),
        (dict(Q=np.diag([1.0, 1.0, 1.0, -0.5])), "positive semi-definite"),
        (dict(Q=np.triu(np.ones((4, 4)))), "symmetric"),
        (dict(Q=np.eye(3)), r"Q must have shape \(4, 4\)"),
        (dict(R=0.0), "R = 0.0 must be positive definite"),
        (dict(R=-1.0), "R"),
        (dict(R=np.eye(2)), "R must be a scalar"),
        (dict(xi=[1.18, 0.0, 0.007744]), "not stabilisable: ml"),
        (dict(xi=[1.18, -0.02, 0.007744]), "not stabilisable"),
        (dict(xi=[1.18, 0.0264]), r"xi must have shape"),
        (dict(xi=[1.18, 0.2, 0.007744]), "Xi ="),
        (dict(xi=[-1.0, 0.0264, 0.007744]), "M\\+m"),
        (dict(gravity=0.0), "gravity"),
        (dict(solver="slycot"), "solver must be one of"),
    ],
)
@pytest.mark.parametrize("solver", ["control", "jax"])
def test_bad_inputs(kwargs, match, solver):
    kw = dict(xi=XI_NOMINAL, solver=solver)
    kw.update(kwargs)
    with pytest.raises(ValueError, match=match):
        lqr_gain(**kw)


def test_control_solver_refuses_tracers():
    with pytest.raises(ValueError, match='solver="jax"'):
        jax.jit(lambda v: lqr_gain(v))(jnp.asarray(XI_NOMINAL))


# Under jit the Python-side checks cannot run: every invalid problem of
# test_bad_inputs whose shapes are right must give NaN gains, never a plausible one.
_INVALID_TRACED = [
    dict(Q=-np.eye(4)),
    dict(Q=np.diag([1.0, 1.0, 1.0, -0.5])),
    dict(Q=np.triu(np.ones((4, 4)))),
    dict(Q=np.diag([1.0, np.nan, 1.0, 1.0])),
    dict(R=0.0),
    dict(R=-1.0),
    dict(xi=[1.18, 0.0, 0.007744]),
    dict(xi=[1.18, -0.02, 0.007744]),
    dict(xi=[1.18, 0.2, 0.007744]),
    dict(xi=[-1.0, 0.0264, 0.007744]),
    dict(xi=[1.18, np.inf, 0.007744]),
    dict(gravity=0.0),
    dict(gravity=-9.81),
]


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_jax_gain_under_jit_is_nan_for_invalid_problems(dtype):
    with jax.enable_x64(dtype == "float64"):
        gain = jax.jit(lambda v, q, r, g: lqr_gain(v, q, r, g, solver="jax"))
        base = dict(xi=XI_NOMINAL, Q=Q_PAPER, R=1.0, gravity=9.81)
        args = [jnp.asarray(base[k], dtype) for k in ("xi", "Q", "R", "gravity")]
        good = np.asarray(gain(*args))
        assert np.all(np.isfinite(good))
        np.testing.assert_allclose(good, lqr_gain(XI_NOMINAL, gravity=9.81),
                                   rtol=1e-3 if dtype == "float32" else 1e-9)
        # a PSD Q with zero eigenvalues is valid
        semi = gain(args[0], jnp.diag(jnp.asarray([20.0, 0.0, 100.0, 0.0], dtype)),
                    *args[2:])
        assert np.all(np.isfinite(np.asarray(semi)))
        for bad in _INVALID_TRACED:
            kw = dict(base, **bad)
            K = gain(*[jnp.asarray(kw[k], dtype) for k in ("xi", "Q", "R", "gravity")])
            assert np.all(np.isnan(np.asarray(K))), bad
        # a batch: only the invalid element is NaN
        xs = jnp.asarray([XI_NOMINAL, [1.18, -0.02, 0.007744], XI_IDENTIFIED], dtype)
        Kb = np.asarray(jax.jit(lambda v: lqr_gain_jax(v))(xs))
        assert np.isnan(Kb[1]).all() and np.isfinite(Kb[[0, 2]]).all()


def test_invalid_plant_under_vmap_gives_a_nan_gain(x64):
    from jaxpole.params import sample_params

    plants = sample_params(jax.random.PRNGKey(0), n=3)
    m = plants.pole_mass.at[1].set(-0.1)
    bad = CartPoleParams.tree_unflatten(
        None, [m if n == "pole_mass" else getattr(plants, n) for n in plants.asdict()])
    K = np.asarray(jax.vmap(lambda p: lqr_gain_jax(xi(p), gravity=p.gravity))(bad))
    assert np.isnan(K[1]).all() and np.isfinite(K[[0, 2]]).all()
    # (the gradient through the mask: test_grad_matches_finite_differences)
