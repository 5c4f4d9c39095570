"""Gradient-based identification through the simulator, cross-checked with LS."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from jaxpole.params import CartPoleParams, xi
from jaxpole.sysid import identify_friction, push_experiment, swing_experiment
from jaxpole.sysid.gradient import (
    fit_result_params,
    initial_guess,
    make_gradient_fit,
    prediction_loss,
)
from jaxpole.sysid.inertial import identify_inertial

PLANT = CartPoleParams()


pytestmark = pytest.mark.usefixtures("x64_module")


@pytest.fixture(scope="module")
def data():
    swing = jax.device_get(swing_experiment(PLANT, jax.random.PRNGKey(0)))
    pushes = jax.device_get(push_experiment(PLANT, jnp.array([3.0, 4.5, 6.0]),
                                            jax.random.PRNGKey(1), n_steps=60))
    return swing, pushes


def test_initial_guess_and_params_roundtrip():
    p = initial_guess(PLANT)
    np.testing.assert_allclose(p[:3], xi(PLANT), rtol=1e-12)
    from jaxpole.sysid.gradient import GradientFit

    fit = GradientFit(estimate=p, loss=jnp.zeros(()), history=jnp.zeros(1),
                      grad_norm=jnp.zeros(()), finite=jnp.asarray(True))
    back = fit_result_params(fit, PLANT)
    for name in ("cart_mass", "pole_mass", "pole_com", "pole_inertia",
                 "coulomb_friction", "viscous_friction"):
        np.testing.assert_allclose(getattr(back, name), getattr(PLANT, name),
                                   rtol=1e-12)


def test_prediction_loss_zero_at_truth_and_gradient_matches_fd(data):
    swing, _ = data
    s, f = jnp.asarray(swing.states[None, :40]), jnp.asarray(swing.force[None, :40])
    kw = dict(dt=0.01, horizon=5, stride=10, scale=jnp.ones(4), substeps=1)
    truth = initial_guess(PLANT)
    # the data come from RK4 with exact friction, one step per sample: zero loss
    assert float(prediction_loss(truth, s, f, PLANT, friction="exact", **kw)) < 1e-20
    check_grads(lambda p: prediction_loss(p, s, f, PLANT, friction="smooth", **kw),
                (truth * 1.1,), order=1, modes=["rev"], eps=1e-6, rtol=1e-4)


def test_gradient_fit_recovers_plant_and_agrees_with_least_squares(data):
    swing, pushes = data
    forces = np.broadcast_to(pushes.force[:, None], pushes.states.shape[:2])
    groups = ((swing.measured[None], swing.force[None]), (pushes.states, forces))
    truth = np.asarray(initial_guess(PLANT))
    p0 = truth * np.array([1.2, 0.8, 1.25, 0.8, 1.2])  # 20-25 % off
    fit = make_gradient_fit(n_iter=200, horizon=10, stride=10, learning_rate=0.05,
                            substeps=1)(p0, groups, PLANT)
    assert bool(fit.finite) and float(fit.history[-1]) < 1e-3 * float(fit.history[0])
    est = np.asarray(fit.estimate)
    np.testing.assert_allclose(est, truth, rtol=0.02)
    # cross-check against the least-squares routes on the same experiments
    s = swing.measured
    ls_xi = identify_inertial(swing.t, *s.T, swing.force, coulomb=2.04, viscous=4.26)
    fr = identify_friction(pushes.as_pushes())
    np.testing.assert_allclose(est[:3], np.asarray(ls_xi.xi), rtol=0.02)
    np.testing.assert_allclose(est[3:], np.asarray(fr.kp)[1:], rtol=0.02)
    np.testing.assert_allclose(est[0], float(fr.total_mass), rtol=0.02)
