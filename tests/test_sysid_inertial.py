"""Inertial identification by partial state-variable filtering (Sec. 2.3, Eq. 15-25)."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from scipy.integrate import quad

from jaxpole.params import CartPoleParams, xi
from jaxpole.sysid import inertial, realistic_sensing, status, swing_experiment
from jaxpole.sysid.inertial import identify_inertial, identify_inertial_arrays
from tests import test_sysid_reference as ref

PLANT = CartPoleParams()


pytestmark = pytest.mark.usefixtures("x64_module")


@pytest.fixture(scope="module")
def truth():
    return np.asarray(xi(PLANT))


@pytest.fixture(scope="module")
def clean_swing():
    return jax.device_get(swing_experiment(PLANT, jax.random.PRNGKey(0)))


def run(d, **kw):
    s = np.asarray(d.measured)
    return identify_inertial(np.asarray(d.t), *s.T, np.asarray(d.force),
                             coulomb=float(d.coulomb), viscous=float(d.viscous), **kw)


# ------------------------------------------------------------- discretisation


@pytest.mark.parametrize("lam, h", [(10.0, 0.01), (2.0, 0.01), (1e-2, 0.01)])
def test_filter_weights_are_exact_for_piecewise_linear_and_held_signals(lam, h):
    decay, w0, w1, zoh = (float(v) for v in inertial._filter_weights(
        jnp.asarray(lam), jnp.asarray(h), "exact"))
    kern = lambda s: np.exp(-lam * (h - s))  # noqa: E731
    np.testing.assert_allclose(decay, np.exp(-lam * h), rtol=1e-14)
    np.testing.assert_allclose(w0, quad(lambda s: kern(s) * (1 - s / h), 0, h)[0],
                               rtol=1e-10)
    np.testing.assert_allclose(w1, quad(lambda s: kern(s) * s / h, 0, h)[0],
                               rtol=1e-10)
    np.testing.assert_allclose(zoh, quad(kern, 0, h)[0], rtol=1e-12)


def test_discretisation_error_exact_vs_paper_rectangle_rule():
    """I(t) = int_0^t e^{-lam (t - s)} X(s) ds for X = sin(6 s) at h = 0.01, lam = 10.

    Measured: the exact-exponential first-order hold is within 3.0e-4 of the
    quadrature (relative to max |I|; the O(h^2) trapezoid error (w h)^2/12); the
    paper's Eq. (22) rectangle rule is off by 11 % (its (e^{lam h} - 1)/lam
    weight is also e^{lam h} times the exact hold weight).
    """
    lam, h, n = 10.0, 0.01, 201
    t = h * np.arange(n)
    X = np.sin(6 * t)
    want = np.array([quad(lambda s, tk=tk: np.exp(-lam * (tk - s)) * np.sin(6 * s),
                          0, tk)[0] for tk in t])

    def integral(method):
        decay, w0, w1, _ = (float(v) for v in inertial._filter_weights(
            jnp.asarray(lam), jnp.asarray(h), method))
        out, acc = [0.0], 0.0
        for k in range(1, n):
            acc = decay * acc + w0 * X[k - 1] + w1 * X[k]
            out.append(acc)
        return np.array(out)

    scale = np.abs(want).max()
    err_exact = np.abs(integral("exact") - want).max() / scale
    err_paper = np.abs(integral("paper") - want).max() / scale
    print(f"max error / max |I|: exact {err_exact:.2e}, paper {err_paper:.2e}")
    assert err_exact < 4e-4  # O(h^2): (6 h)^2 / 12 = 3e-4
    assert 0.05 < err_paper < 0.3


# ----------------------------------------------------------- accuracy (issue)


def test_clean_jaxpole_swing_within_2_percent_and_paper_rule_is_not(clean_swing,
                                                                    truth):
    d = clean_swing
    assert d.t.shape == (200,)  # 200 samples, h = 0.01, 2 s
    res = run(d)
    assert int(res.status) == status.OK
    np.testing.assert_allclose(res.xi, truth, rtol=0.02)
    np.testing.assert_allclose(res.xi, truth, rtol=5e-4)  # measured 1.4e-4
    assert float(res.condition) < 10 and float(res.relative_residual) < 1e-3
    paper = run(d, method="paper")
    # measured [5.7, 59.5, 64.0] %
    assert np.abs(np.asarray(paper.xi) / truth - 1).max() > 0.2
    # without the restarts at reversals the stick-slip steps corrupt the integrals
    no_reset = run(d, reset_on_reversal=False)
    assert np.abs(np.asarray(no_reset.xi) / truth - 1).max() > 0.02


def test_realistic_sensing_within_5_percent_vmapped(truth):
    """Quantised encoders, 1-count Gaussian noise, backward-difference velocities."""
    keys = jax.random.split(jax.random.PRNGKey(3), 3)
    exp = jax.jit(jax.vmap(lambda k: swing_experiment(
        PLANT, k, sensing=realistic_sensing())))
    d = exp(keys)
    fit = jax.jit(jax.vmap(lambda t, s, f, c, v: identify_inertial_arrays(
        t, s, f, coulomb=c, viscous=v, differentiate=True)))
    res = fit(d.t, d.measured, d.force, d.coulomb, d.viscous)
    assert np.all(np.asarray(res.status) == status.OK)
    err = np.abs(np.asarray(res.xi) / truth - 1)
    assert err.max() < 0.05, err  # measured max 1.9 % (these 3 seeds)
    # vmap == loop (through the Python entry point)
    one = run(jax.tree_util.tree_map(lambda a: a[2], jax.device_get(d)),
              differentiate=True)
    np.testing.assert_allclose(res.xi[2], one.xi, rtol=1e-9)
    # the backward differences lag by h/2: used as they are, xi is off by ~10 %
    lagged = run(jax.tree_util.tree_map(lambda a: a[2], jax.device_get(d)))
    assert np.abs(np.asarray(lagged.xi) / truth - 1).max() > 0.05


def test_independent_integrator_swing_within_2_percent():
    t, s, f = ref.swing()
    res = identify_inertial(t, *s.T, f, coulomb=ref.NOMINAL["Fc"],
                            viscous=ref.NOMINAL["k"])
    assert int(res.status) == status.OK
    np.testing.assert_allclose(res.xi, ref.xi(), rtol=0.02)  # measured 3e-4


def test_frictionless_swing_lambda_sweep(truth):
    d = jax.device_get(swing_experiment(PLANT, jax.random.PRNGKey(0), friction="none",
                                        amplitude=0.3, n_samples=120))
    for lam in (2.0, 10.0, 30.0):
        res = identify_inertial(np.asarray(d.t), *np.asarray(d.measured).T,
                                np.asarray(d.force), lam=lam)
        np.testing.assert_allclose(res.xi, truth, rtol=2e-3)


# ----------------------------------------------------------- statuses, errors


def test_no_excitation_is_rank_deficient_with_condition_reported():
    t = 0.01 * np.arange(100)
    z = np.zeros(100)
    res = identify_inertial(t, z, z, np.full(100, np.pi), z, z)
    assert int(res.status) == status.RANK_DEFICIENT
    assert not np.isfinite(float(res.condition))
    assert "no excitation" in status.status_message(res.status)


def test_clamped_cart_is_rank_deficient(clean_swing):
    d = clean_swing
    s = np.asarray(d.measured).copy()
    s[:, 0] = 0.0
    s[:, 1] = 0.0  # the cart never moves: M+m has no regressor
    res = identify_inertial(np.asarray(d.t), *s.T, np.zeros(200))
    assert int(res.status) == status.RANK_DEFICIENT


def test_ill_conditioned_flag_and_transient_rows(clean_swing):
    strict = run(clean_swing, max_condition=1.0)
    assert int(strict.status) == status.ILL_CONDITIONED
    assert 1.0 < float(strict.condition) < 10
    default = run(clean_swing)
    none = run(clean_swing, transient=0.0)
    assert int(none.n_rows) > int(default.n_rows)
    np.testing.assert_allclose(none.xi, default.xi, rtol=1e-3)


def test_traced_nan_gives_status(clean_swing):
    s = np.asarray(clean_swing.measured).copy()
    s[50, 3] = np.nan
    res = jax.jit(identify_inertial_arrays)(clean_swing.t, s, clean_swing.force)
    assert int(res.status) == status.NONFINITE


@pytest.mark.slow
def test_jit_equals_eager(clean_swing):
    d = clean_swing
    t, s, f = (jnp.asarray(a[:30]) for a in (d.t, d.measured, d.force))
    eager = identify_inertial_arrays(t, s, f, coulomb=2.04, viscous=4.26,
                                     transient=0.05)  # not jitted
    jitted = identify_inertial(*(np.asarray(a) for a in (t, *s.T, f)), coulomb=2.04,
                               viscous=4.26, transient=0.05)
    np.testing.assert_allclose(eager.xi, jitted.xi, rtol=1e-10)


def test_jit_equals_eager_pieces_and_no_retrace(clean_swing):
    d = clean_swing
    for method in ("exact", "paper"):
        args = (jnp.asarray(10.0), jnp.asarray(0.01))
        eager = inertial._filter_weights(*args, method)
        jitted = jax.jit(inertial._filter_weights, static_argnums=2)(*args, method)
        np.testing.assert_allclose(eager, jitted, rtol=1e-13)
    q = jnp.sin(jnp.asarray(d.t))
    np.testing.assert_allclose(inertial.central_difference(d.t, q),
                               jax.jit(inertial.central_difference)(d.t, q), rtol=1e-13)
    np.testing.assert_allclose(inertial.central_difference(d.t, q), jnp.cos(d.t),
                               atol=4e-5)  # second order: h^2/6 inside, h^2/3 at ends
    run(d)
    before = inertial._jitted._cache_size()
    s = np.asarray(d.measured)
    identify_inertial(np.asarray(d.t), *(s * 1.001).T, np.asarray(d.force) * 0.9,
                      coulomb=2.0, viscous=4.0, lam=12.0, transient=0.2)
    assert inertial._jitted._cache_size() == before


def test_regression_gradient_matches_finite_differences(clean_swing):
    d = clean_swing
    t, s, f = (jnp.asarray(a[:12]) for a in (d.t, d.measured, d.force))

    def out(lam, g):
        H, F, _ = inertial.regression(t, s, f, lam=lam, gravity=g, coulomb=2.04,
                                      viscous=4.26)
        return jnp.sum(H**2) + jnp.sum(F**2)

    check_grads(out, (jnp.asarray(10.0), jnp.asarray(9.81)), order=1,
                modes=["rev"])


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(t=lambda t: t[:10]), "t has 10 samples; at least 20"),
        (dict(t=lambda t: t[::-1]), "strictly increasing"),
        (dict(t=lambda t: t ** 1.01), "uniformly sampled"),
        (dict(x=lambda x: np.where(np.arange(x.size) == 5, np.nan, x)),
         "x contains NaN/inf at index 5"),
        (dict(theta_dot=lambda v: v[:-1]), "theta_dot has 199 samples but t has 200"),
        (dict(force=lambda f: np.ones((200, 2))), "force must have a scalar or shape"),
    ],
)
def test_bad_input_raises(clean_swing, change, message):
    d = clean_swing
    s = np.asarray(d.measured)
    args = dict(t=np.asarray(d.t), x=s[:, 0], x_dot=s[:, 1], theta=s[:, 2],
                theta_dot=s[:, 3], force=np.asarray(d.force))
    for name, fn in change.items():
        args[name] = fn(args[name])
    with pytest.raises(ValueError, match=re.escape(message)):
        identify_inertial(**args)


def test_bad_options_raise(clean_swing):
    d = clean_swing
    s = np.asarray(d.measured)
    a = (np.asarray(d.t), *s.T, np.asarray(d.force))
    with pytest.raises(ValueError, match="method must be one of"):
        identify_inertial(*a, method="simpson")
    with pytest.raises(ValueError, match="lam = -1"):
        identify_inertial(*a, lam=-1)
    with pytest.raises(ValueError, match="transient = 5 s"):
        identify_inertial(*a, transient=5.0)
