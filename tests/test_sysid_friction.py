"""Friction identification (Sec. 2.2, Eq. 5-14): routes, Eq. (12)-(14), accuracy."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from jaxpole.params import CartPoleParams
from jaxpole.sysid import (
    PAPER_PUSH_FORCES,
    combine_pushes,
    fit_push,
    identify_friction,
    identify_friction_arrays,
    pad_pushes,
    push_experiment,
    realistic_sensing,
    status,
    step_response_shape,
)
from tests import test_sysid_reference as ref

TRUTH = np.array([1.18, 2.04, 4.26])  # [M+m, F_c, k] of the nominal plant


pytestmark = pytest.mark.usefixtures("x64_module")


@pytest.fixture(scope="module")
def batched_core():
    """The core vmapped over experiments, jitted once for the module."""
    return jax.jit(jax.vmap(identify_friction_arrays))


@pytest.fixture(scope="module")
def noisy_experiments():
    params = CartPoleParams()
    keys = jax.random.split(jax.random.PRNGKey(7), 2)
    exp = jax.jit(jax.vmap(lambda k: push_experiment(
        params, jnp.array(PAPER_PUSH_FORCES), k, sensing=realistic_sensing())))
    return jax.device_get(exp(keys))


@pytest.fixture(scope="module")
def clean_pushes():
    d = push_experiment(CartPoleParams(), jnp.array(PAPER_PUSH_FORCES),
                        jax.random.PRNGKey(0))
    return jax.device_get(d)


def eq10(t, f_in, total_mass, fc, k, x0=0.0):
    """Eq. (10) written out by hand."""
    a = total_mass
    return x0 + (f_in - fc) * (t / k - a / k**2 + a / k**2 * np.exp(-k / a * t))


# ---------------------------------------------------------------------------- Eq. 10


def test_step_response_shape_matches_eq10_and_is_smooth_across_series_branch():
    t = np.linspace(0.0, 1.5, 151)
    g = np.asarray(step_response_shape(jnp.asarray(t), 4.26 / 1.18))
    p3 = (5.0 - 2.04) / 4.26
    np.testing.assert_allclose(p3 * g, eq10(t, 5.0, 1.18, 2.04, 4.26), atol=1e-12)
    # series branch (|rate tau| < 1e-3) agrees with the closed form just outside it
    z = np.array([0.999e-3, 1.001e-3])
    vals = np.asarray(step_response_shape(jnp.asarray(z), 1.0)) / z
    np.testing.assert_allclose(vals, z / 2 - z**2 / 6 + z**3 / 24, rtol=1e-9)


def test_step_response_shape_gradient_matches_finite_differences():
    check_grads(lambda r: step_response_shape(jnp.linspace(0.0, 1.0, 11), r),
                (jnp.asarray(3.6),), order=1, modes=["rev", "fwd"])


def test_both_routes_recover_eq9_eq11_on_eq10_data():
    """Independent reference: x(t) of Eq. (10) by hand; p1..p4 by Eq. (9), (11)."""
    t = np.arange(120) * 0.01
    f_in = 4.2
    x = eq10(t, f_in, 1.18, 2.04, 4.26, x0=-0.2)
    out = jax.jit(fit_push)(jnp.asarray(t), jnp.asarray(x), jnp.asarray(f_in),
                            jnp.ones(120))
    p1 = (f_in - 2.04) / (f_in * 1.18)
    p2 = 4.26 / 1.18
    p3 = (f_in - 2.04) / 4.26
    np.testing.assert_allclose(out["p12"], [p1, p2], rtol=2e-4)  # trapezoid O(h^2)
    np.testing.assert_allclose(out["p34"], [p3, p2], rtol=1e-9)
    np.testing.assert_allclose(out["offset2"], -0.2, atol=1e-12)
    assert int(out["status1"]) == int(out["status2"]) == status.OK


def test_combine_pushes_solves_eq12_by_hand():
    forces = np.array([3.0, 4.5, 6.0])
    a, fc, k = TRUTH
    p1 = (forces - fc) / (forces * a)
    p2 = np.full(3, k / a)
    p3 = (forces - fc) / k
    valid = jnp.ones(3, bool)
    kp1, cond1, st1 = combine_pushes(jnp.asarray(p1), jnp.asarray(p2),
                                     jnp.asarray(forces), valid,
                                     route="transfer_function")
    kp2, _, st2 = combine_pushes(jnp.asarray(p3), jnp.asarray(p2), jnp.asarray(forces),
                                 valid, route="curve_fit")
    np.testing.assert_allclose(kp1, TRUTH, rtol=1e-10)
    np.testing.assert_allclose(kp2, TRUTH, rtol=1e-10)
    assert int(st1) == int(st2) == status.OK and np.isfinite(float(cond1))
    # one force only: M+m and F_c cannot be separated
    _, _, st_one = combine_pushes(jnp.asarray(p1), jnp.asarray(p2),
                                  jnp.full(3, 3.0), valid, route="transfer_function")
    assert int(st_one) == status.RANK_DEFICIENT


# ----------------------------------------------------------------- accuracy (issue)


def test_jaxpole_pushes_clean_within_1_percent_and_paper_route_bias(clean_pushes):
    res = identify_friction(clean_pushes.as_pushes())
    assert res.corrected and int(res.status) == status.OK
    np.testing.assert_allclose(res.kp, TRUTH, rtol=0.01)
    # measured: curve_fit_com and transfer_function_com within 2e-4 relative
    for route in (res.curve_fit_com, res.transfer_function_com):
        np.testing.assert_allclose(route.kp, TRUTH, rtol=1e-3)
        np.testing.assert_allclose(route.pole_ratio, 0.0264 / 1.18, rtol=2e-3)
    # the paper's Eq. (10) ignores the swinging pole: on jaxpole's coupled plant its
    # curve fit is off by ~-13.5 % (M+m), +14 % (F_c), -7 % (k); pinned so a change
    # in either the simulator or the routes is noticed.
    err = np.asarray(res.curve_fit.kp) / TRUTH - 1
    assert -0.16 < err[0] < -0.10 and 0.10 < err[1] < 0.17 and -0.10 < err[2] < -0.04


def test_jaxpole_pushes_realistic_sensing_within_3_percent_vmapped(
        batched_core, noisy_experiments):
    d = noisy_experiments
    batched = batched_core(d.t, d.x, d.force, d.mask, d.theta)
    assert np.all(np.asarray(batched.status) == status.OK)
    err = np.abs(np.asarray(batched.kp) / TRUTH - 1)
    assert err.max() < 0.03, err  # measured max 0.13 % (these 2 seeds)
    # vmap == loop (the Python entry point pads differently: same numbers)
    one = identify_friction(jax.tree_util.tree_map(lambda a: a[1], d).as_pushes())
    np.testing.assert_allclose(batched.kp[1], one.kp, rtol=1e-7)
    np.testing.assert_allclose(batched.curve_fit.params[1], one.curve_fit.params,
                               rtol=1e-7)


def test_independent_integrator_pushes_within_1_percent():
    pushes = ref.pushes(PAPER_PUSH_FORCES)
    res = identify_friction(pushes)
    assert int(res.status) == status.OK
    np.testing.assert_allclose(res.kp, TRUTH, rtol=0.01)  # measured 7e-4
    np.testing.assert_allclose(res.transfer_function_com.kp, TRUTH, rtol=0.01)
    paper_only = identify_friction([p[:3] for p in pushes])
    assert not paper_only.corrected
    np.testing.assert_allclose(paper_only.kp, res.curve_fit.kp, rtol=1e-9)
    assert int(paper_only.curve_fit_com.status) == status.NOT_AVAILABLE


@pytest.mark.slow
def test_fixed_pole_ratio_prior_and_mirrored_pushes(clean_pushes):
    pushes = clean_pushes.as_pushes()
    fixed = identify_friction(pushes, pole_ratio=0.0264 / 1.18)
    np.testing.assert_allclose(fixed.kp, TRUTH, rtol=1e-3)
    np.testing.assert_allclose(fixed.curve_fit_com.pole_ratio, 0.0264 / 1.18)
    mirrored = [(t, -x, -f, -th) for t, x, f, th in pushes]
    res_m = identify_friction(mirrored)
    np.testing.assert_allclose(res_m.kp, identify_friction(pushes).kp, rtol=1e-9)


# ------------------------------------------------------------ statuses and errors


def test_push_below_coulomb_gets_no_motion_and_is_left_out(clean_pushes):
    params = CartPoleParams()
    weak = jax.device_get(push_experiment(params, jnp.array([1.5]),
                                          jax.random.PRNGKey(1)))
    pushes = clean_pushes.as_pushes() + weak.as_pushes()
    res = identify_friction(pushes)
    assert int(res.push_status[-1]) == status.NO_MOTION
    assert int(res.status) == status.OK
    np.testing.assert_allclose(res.kp, TRUTH, rtol=0.01)
    only_weak = identify_friction(weak.as_pushes() * 2)
    assert int(only_weak.status) == status.RANK_DEFICIENT
    assert "no motion" in status.status_message(only_weak.push_status[0])


def test_same_force_twice_is_rank_deficient_with_condition(clean_pushes):
    p = clean_pushes.as_pushes()[0]
    res = identify_friction([p, p])
    assert int(res.status) == status.RANK_DEFICIENT
    assert int(res.transfer_function.status) == status.RANK_DEFICIENT


def test_traced_nan_gives_nonfinite_status_per_element(batched_core,
                                                       noisy_experiments):
    d = noisy_experiments
    x = np.array(d.x)
    x[0, 2, 10] = np.nan
    f = np.array(d.force)
    f[1, :] = np.nan  # every push of experiment 1
    res = batched_core(d.t, x, f, d.mask, d.theta)
    assert int(res.push_status[0, 2]) == status.NONFINITE
    assert int(res.status[0]) == status.OK  # the other five pushes still identify
    np.testing.assert_allclose(res.kp[0], TRUTH, rtol=0.03)
    assert np.all(np.asarray(res.push_status[1]) == status.NONFINITE)
    assert int(res.status[1]) != status.OK


def test_per_sample_force_and_force_spread(clean_pushes):
    pushes = clean_pushes.as_pushes()
    per = [(t, x, np.full(t.shape, f), th) for t, x, f, th in pushes]
    res = identify_friction(per)
    np.testing.assert_allclose(res.kp, identify_friction(pushes).kp, rtol=1e-9)
    t, x, f, th = pushes[0]
    varying = f * (1 + 0.2 * np.sin(20 * t))
    res2 = identify_friction([(t, x, varying, th)] + pushes[1:])
    assert int(res2.push_status[0]) == status.FORCE_NOT_CONSTANT


def test_no_retracing_for_new_values_or_similar_lengths(clean_pushes):
    from jaxpole.sysid import friction

    pushes = clean_pushes.as_pushes()
    identify_friction(pushes)
    before = friction._jitted_core._cache_size()
    shifted = [(t, x + 0.01, f * 1.01, th) for t, x, f, th in pushes]
    identify_friction(shifted)  # new values
    identify_friction([(t[:-3], x[:-3], f, th[:-3]) for t, x, f, th in pushes])
    identify_friction(pushes[:5])  # 5 pushes pad to the same bucket as 6
    assert friction._jitted_core._cache_size() == before


def test_jit_equals_eager():
    forces = jnp.array([3.0, 4.5, 6.0])
    pa, pb = (forces - 2.04) / (forces * 1.18), jnp.full(3, 3.61)
    valid = jnp.array([True, True, False])
    fn = lambda a, b: combine_pushes(a, b, forces, valid, route="transfer_function")  # noqa: E731
    for e, j in zip(fn(pa, pb), jax.jit(fn)(pa, pb), strict=True):
        np.testing.assert_allclose(e, j, rtol=1e-12)
    tau = jnp.linspace(0, 1, 7)
    np.testing.assert_allclose(step_response_shape(tau, 2.0),
                               jax.jit(step_response_shape)(tau, 2.0), rtol=1e-13)


def test_exp_filter_matches_quadrature_of_piecewise_linear_input():
    """y(t) = int_0^t e^{-r (t - s)} ds/ds' ds' for a piecewise-linear s, by hand."""
    from scipy.integrate import quad

    from jaxpole.sysid.friction import _exp_filter

    t = np.arange(12) * 0.01
    s = np.sin(7 * t) ** 2
    y = np.asarray(_exp_filter(jnp.asarray(3.0), jnp.asarray(t), jnp.asarray(s)))
    slope = lambda u: np.diff(s)[min(int(u / 0.01), 10)] / 0.01  # noqa: E731
    want = [quad(lambda u, tk=tk: np.exp(-3 * (tk - u)) * slope(u), 0, tk,
                 points=t[1:-1], limit=200)[0] for tk in t]
    np.testing.assert_allclose(y, want, atol=1e-12)


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda t, x, f: (t[:5], x[:5], f), "at least 8"),
        (lambda t, x, f: (t[::-1], x, f), "strictly increasing"),
        (lambda t, x, f: (t * (1 + 0.1 * (np.arange(t.size) > 30)), x, f),
         "uniformly"),
        (lambda t, x, f: (t, np.where(np.arange(x.size) == 3, np.nan, x), f),
         "pushes[0].x contains NaN"),
        (lambda t, x, f: (t, x[:-1], f), "lengths must match"),
        (lambda t, x, f: (t, x, np.ones(3)), "pushes[0].force has 3 samples"),
    ],
)
def test_bad_pushes_raise_clear_errors(clean_pushes, mutate, message):
    t, x, f, _ = clean_pushes.as_pushes()[0]
    bad = mutate(t.copy(), x.copy(), f)
    with pytest.raises(ValueError, match=re.escape(message)):
        pad_pushes([bad, clean_pushes.as_pushes(with_theta=False)[1]])


def test_structural_errors():
    with pytest.raises(ValueError, match="pushes is empty"):
        identify_friction([])
    t = np.arange(20) * 0.01
    with pytest.raises(ValueError,
                       match=r"pushes\[0\] must be a push: a \(t, x, force\)"):
        identify_friction([(t, t)])
    with pytest.raises(ValueError, match="every push or none must carry theta"):
        identify_friction([(t, t, 3.0, t), (t, t, 4.0)])
    with pytest.raises(ValueError, match="max_duration"):
        identify_friction([(t, t, 3.0)], max_duration=-1)
