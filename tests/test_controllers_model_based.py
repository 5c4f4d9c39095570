"""The assembled model-based controller (Sec. 3) and its paper-level behaviour."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from jaxpole.controllers import lqr_gain, make_model_based, model_based_from_params
from jaxpole.evaluate import evaluate
from jaxpole.params import CartPoleParams, sample_params, stack_params, xi

P = CartPoleParams()
KEY = jax.random.PRNGKey(0)
F_MAX = 2.0  # the documented F_max (eval/README.md)
_MB = make_model_based(xi(P), 2.04, 4.26, f_max=F_MAX)


def test_nominal_plant_success_with_barriers_rail_without():
    batch = stack_params([P, P])
    on = evaluate(model_based_from_params(P, f_max=F_MAX), batch, KEY)
    off = evaluate(model_based_from_params(P, f_max=F_MAX, barriers=False), batch,
                   KEY)
    # measured: with barriers success, max|x| = 0.129 m, up at t = 6.9 s;
    # without barriers the same F_max drives the cart to |x| = 1.0 m (rail at 0.2 m)
    assert bool(on.success[0]) and int(on.failure[0]) == 0
    assert float(on.max_abs_x[0]) < 0.2
    assert float(on.final_angle_error[0]) < 0.01
    assert int(off.failure[0]) == 1 and float(off.max_abs_x[0]) > 0.2


def test_batch_build_matches_single_builds():
    plants = sample_params(jax.random.PRNGKey(5), n=3)
    batch = model_based_from_params(plants, f_max=F_MAX)
    gains = batch.data.inner.data.balance.data
    assert gains.shape == (3, 4)
    for i in range(3):
        p = jax.tree_util.tree_map(lambda v, i=i: v[i], plants)
        K = lqr_gain(np.asarray(xi(p), float), gravity=float(p.gravity))
        np.testing.assert_allclose(gains[i], K, rtol=2e-4)
        single = model_based_from_params(p, f_max=F_MAX)
        obs = jnp.array([0.03, -0.2, 2.0 - 0.1 * i, 1.5])
        f_b, _ = batch.act_fn(jax.tree_util.tree_map(lambda v, i=i: v[i], batch.data),
                              single.init(KEY), obs, KEY)
        f_s, _ = single.act(single.init(KEY), obs, KEY)
        np.testing.assert_allclose(f_b, f_s, rtol=1e-4)


def test_act_invariant_to_theta_wrapping():
    c = make_model_based(xi(P), 2.04, 4.26, f_max=F_MAX)
    cs = c.init(KEY)
    for th in (0.05, -0.1, 0.5, 2.0, 3.1, -3.1):
        for v in (0.0, 0.3):
            obs = jnp.array([0.02, v, th, -0.7])
            f1, _ = c.act(cs, obs, KEY)
            f2, _ = c.act(cs, obs.at[2].add(-2 * np.pi), KEY)
            f3, _ = c.act(cs, obs.at[2].add(2 * np.pi), KEY)
            np.testing.assert_allclose([f2, f3], [f1, f1], rtol=1e-4, atol=1e-4)


def test_uses_identified_quantities_only():
    # Built from identified xi, Fc, k: the LQR part is the paper's K at g = 9.8
    c = make_model_based([1.18, 0.0264, 0.007744], 2.0417, 4.2638, f_max=F_MAX,
                         gravity=9.8)
    K = c.data.inner.data.balance.data
    np.testing.assert_allclose(K, [-4.4721, -6.3036, -49.6229, -10.8670], rtol=1e-5)
    assert float(c.data.coulomb) == pytest.approx(2.0417)
    nofric = make_model_based(xi(P), 2.0, 4.0, friction_compensation=False)
    assert nofric.name == "model_based"


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(f_max=0.0), "f_max"),
        (dict(f_max=-2.0), "f_max"),
        (dict(f_max=7.0, force_limit=6.0), "above the force bound"),
        (dict(x_max=0.0), "x_max"),
        (dict(x_max=-0.1), "x_max"),
        (dict(Q=-np.eye(4)), "Q must be positive semi-definite"),
        (dict(R=0.0), "R"),
        (dict(Q=np.eye(2)), "Q must have shape"),
        (dict(threshold=-0.1), "threshold"),
    ],
)
def test_bad_inputs(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_model_based(xi(P), 2.04, 4.26, **kwargs)


def test_bad_model_and_friction():
    with pytest.raises(ValueError, match="not stabilisable"):
        make_model_based([1.18, 0.0, 0.007], 2.04, 4.26)
    with pytest.raises(ValueError, match="xi must have shape"):
        make_model_based([1.18, 0.02], 2.04, 4.26)
    with pytest.raises(ValueError, match="coulomb"):
        make_model_based(xi(P), -1.0, 4.26)
    with pytest.raises(ValueError, match="above the force bound"):
        model_based_from_params(P, f_max=6.5)
    with pytest.raises(ValueError, match="above the force bound"):
        model_based_from_params(P.replace(force_limit=1.0))  # default F_max 2 N


@settings(max_examples=40, deadline=None)
@given(
    x=st.floats(-0.19, 0.19), v=st.floats(-0.9, 0.9), th=st.floats(-np.pi, np.pi),
    th_d=st.floats(-8.0, 8.0),
)
def test_mirror_symmetry(x, v, th, th_d):
    # the plant is mirror symmetric (x, th) -> (-x, -th); so is every part of the law
    # (sgn(0) = +1 in the pump breaks it only on the set th_d cos(th) = 0)
    assume(abs(th_d * np.cos(th)) > 1e-3 and abs(v) > 1e-6)
    obs = jnp.array([x, v, th, th_d], jnp.float32)
    f1, _ = _MB.act(_MB.init(KEY), obs, KEY)
    f2, _ = _MB.act(_MB.init(KEY), -obs, KEY)
    np.testing.assert_allclose(f2, -f1, rtol=1e-4, atol=1e-3)
