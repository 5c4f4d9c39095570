"""Tests of the extended Kalman filter in front of a controller (observer.py, F1-F6)."""

import dataclasses

import chex
import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from jaxpole.controller import Controller
from jaxpole.controllers.base import make_constant, make_linear_feedback
from jaxpole.controllers.lqr import linearize
from jaxpole.controllers.observer import (
    FilterState,
    acceleration_covariance,
    make_filtered,
    measurement_covariance,
    predict,
    update,
)
from jaxpole.integrate import step
from jaxpole.params import nominal, sample_params, stack_params, xi
from jaxpole.plant import Realism, paper_sensor_noise
from jaxpole.simulate import simulate

KEY = jax.random.key(0)


def test_acceleration_covariance_by_hand():
    q = np.asarray(acceleration_covariance(3.0, 12.0, 0.02))
    g = np.array([0.5 * 0.02**2, 0.02])  # [h^2/2, h]
    np.testing.assert_allclose(q[:2, :2], 9.0 * np.outer(g, g), rtol=1e-6)
    np.testing.assert_allclose(q[2:, 2:], 144.0 * np.outer(g, g), rtol=1e-6)
    assert q[0, 0] == pytest.approx(9 * 4e-8, rel=1e-5)  # 9 (2e-4)^2
    assert q[1, 1] == pytest.approx(9 * 4e-4, rel=1e-5)
    np.testing.assert_array_equal(q[:2, 2:], 0.0)
    np.testing.assert_array_equal(q[2:, :2], 0.0)


def test_measurement_covariance_adds_quantisation_variance():
    r = Realism(noise_std=jnp.array([0.2, 0.1, 0.0, 0.3]),
                quantisation=jnp.array([0.1, 0.0, 0.012, 0.0]))
    np.testing.assert_allclose(
        np.diag(measurement_covariance(r)),
        [0.04 + 0.01 / 12, 0.01, 0.012**2 / 12, 0.09], rtol=1e-6)


def _frictionless():
    return nominal().replace(coulomb_friction=0.0, viscous_friction=0.0)


def test_covariance_converges_to_the_discrete_kalman_filter_of_python_control(x64):
    # At the upright equilibrium the EKF is the linear Kalman filter of the
    # discretised Eq. (34): its prior covariance must converge to dlqe's Riccati
    # solution and its gain (predictor form A K) to dlqe's L.
    model, h = _frictionless(), 0.01
    A, _ = linearize(xi(model), model.gravity)
    a_d = scipy.linalg.expm(np.asarray(A) * h)
    q = acceleration_covariance(3.0, 12.0, h)
    r = measurement_covariance(paper_sensor_noise())
    zero = jnp.zeros(4)
    jac = jax.jacfwd(lambda s: step(model, s, 0.0, h, friction="none"))(zero)
    np.testing.assert_allclose(jac, a_d, atol=1e-7)  # RK4 of a linear system

    @jax.jit
    def run(est, cov):
        def body(_, carry):
            prior, prior_cov = predict(model, carry[0], carry[1], 0.0, h, q,
                                       friction="none")
            return (*update(prior, prior_cov, zero, r), prior_cov)

        return jax.lax.fori_loop(0, 3000, body, (est, cov, cov))

    est, _, prior_cov = run(zero, r)
    L, P, _ = control.dlqe(a_d, np.eye(4), np.eye(4), np.asarray(q), np.asarray(r))
    np.testing.assert_allclose(prior_cov, P, rtol=1e-4, atol=1e-12)
    gain = np.asarray(prior_cov) @ np.linalg.inv(np.asarray(prior_cov + r))
    np.testing.assert_allclose(a_d @ gain, L, rtol=1e-4, atol=1e-10)
    np.testing.assert_array_equal(est, 0.0)


def test_one_step_matches_a_numpy_ekf_with_finite_difference_jacobian(x64):
    model, h, u = nominal(), 0.01, 1.7
    x_hat = np.array([0.05, 0.3, 2.0, -1.5])
    m = np.random.default_rng(0).normal(size=(4, 4))
    cov = 0.01 * (m @ m.T + np.eye(4))
    y = np.array([0.09, 0.2, 2.1, -1.2])
    q = np.asarray(acceleration_covariance(3.0, 12.0, h))
    r = np.diag([0.01, 0.02, 0.03, 0.04])

    def f(s):
        return np.asarray(step(model, jnp.asarray(s), u, h, friction="exact"))

    eps = 1e-6
    jac = np.stack([(f(x_hat + eps * e) - f(x_hat - eps * e)) / (2 * eps)
                    for e in np.eye(4)], axis=1)
    prior = f(x_hat)
    prior_cov = jac @ cov @ jac.T + q
    gain = prior_cov @ np.linalg.inv(prior_cov + r)
    expect_x = prior + gain @ (y - prior)
    expect_p = (np.eye(4) - gain) @ prior_cov  # the standard form, equal to Joseph's

    p_j, pc_j = predict(model, jnp.asarray(x_hat), jnp.asarray(cov), u, h,
                        jnp.asarray(q), friction="exact")
    x_j, c_j = update(p_j, pc_j, jnp.asarray(y), jnp.asarray(r))
    np.testing.assert_allclose(pc_j, prior_cov, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(x_j, expect_x, rtol=1e-9)
    np.testing.assert_allclose(c_j, expect_p, rtol=1e-6, atol=1e-12)


def test_small_matrix_helpers_match_numpy(x64):
    from jaxpole.controllers.observer import _matmul, _spd_solve

    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(4, 4)), rng.normal(size=(4, 3))
    np.testing.assert_allclose(_matmul(jnp.asarray(a), jnp.asarray(b)), a @ b,
                               rtol=1e-12)
    spd = a @ a.T + 0.1 * np.eye(4)
    np.testing.assert_allclose(_spd_solve(jnp.asarray(spd), jnp.asarray(b)),
                               np.linalg.solve(spd, b), rtol=1e-9)
    batch = jax.vmap(_spd_solve)(jnp.stack([jnp.asarray(spd)] * 2),
                                 jnp.stack([jnp.asarray(b), 2 * jnp.asarray(b)]))
    np.testing.assert_allclose(batch[1], 2 * np.linalg.solve(spd, b), rtol=1e-9)


def test_angle_innovation_is_wrapped():
    prior = jnp.array([0.0, 0.0, np.pi - 0.01, 0.0])
    y = jnp.array([0.0, 0.0, -np.pi + 0.01, 0.0])  # 0.02 rad further on
    est, _ = update(prior, 0.01 * jnp.eye(4), y, 0.01 * jnp.eye(4))
    assert float(est[2]) == pytest.approx(np.pi, abs=1e-5)  # half way: equal P, R


def test_first_sample_starts_at_the_measurement_and_the_controller_sees_the_estimate():
    real = paper_sensor_noise()
    c = make_filtered(make_linear_feedback(jnp.array([1.0, 0.0, 0.0, 0.0])),
                      nominal(), real)
    s = c.init(KEY)
    y = jnp.array([0.05, 0.1, 3.0, 0.2])
    force, s = c.act(s, y, KEY)
    np.testing.assert_array_equal(s.estimate, y)
    np.testing.assert_allclose(s.covariance, measurement_covariance(real))
    assert float(force) == pytest.approx(-0.05)  # u = -K x^ on the estimate
    force, s2 = c.act(s, y, KEY)
    assert float(force) == pytest.approx(-float(s2.estimate[0]))
    assert float(s2.estimate[0]) != float(y[0])  # the second sample is filtered


@dataclasses.dataclass(frozen=True)
class _Count:
    def __call__(self, data, state, obs, key):
        return state + 1.0, state + 1.0


def test_wrapped_controller_acts_at_its_own_period_and_its_force_is_held():
    counter = Controller(data=(), init_fn=lambda d, k: jnp.zeros(()),
                         act_fn=_Count(), period=0.03)
    c = make_filtered(counter, nominal(), paper_sensor_noise(), sensor_period=0.01)
    assert c.period == 0.01 and c.name.endswith("+ EKF")
    s, forces = c.init(KEY), []
    for _ in range(7):
        f, s = c.act(s, jnp.array([0.0, 0.0, np.pi, 0.0]), KEY)
        forces.append(float(f))
    assert forces == [1, 1, 1, 2, 2, 2, 3]
    assert float(s.force) == 3.0 and int(s.samples) == 7


def test_held_force_is_bounded_for_the_model():
    c = make_filtered(make_constant(50.0), nominal(), paper_sensor_noise())
    f, s = c.act(c.init(KEY), jnp.zeros(4), KEY)
    assert float(f) == 50.0  # commanded unchanged; the rollout bounds it
    assert float(s.force) == float(nominal().force_limit)


def _swing(plant, n=300, seed=1):
    """A passive swing from 1 rad, measured with the paper's noise: states, y."""
    roll = simulate(plant, make_constant(0.0), jnp.array([0.0, 0.0, 1.0, 0.0]),
                    KEY, n_steps=n, dt=0.01)
    noise = 0.1 * jax.random.normal(jax.random.key(seed), (n, 4))
    return roll.states[:-1], roll.states[:-1] + noise


def _estimates(ctrl, ys):
    def body(s, y):
        _, s = ctrl.act(s, y, KEY)
        return s, s.estimate

    return jax.lax.scan(body, ctrl.init(KEY), ys)[1]


def test_filter_removes_most_of_the_paper_noise_on_a_known_plant():
    plant = nominal()
    states, ys = _swing(plant)
    late = slice(100, None)  # after the filter has settled
    rms_meas = np.sqrt(np.mean((ys[late] - states[late]) ** 2, axis=0))
    assert np.all(rms_meas > 0.08)
    # the model is the plant, its exact friction included; measured:
    # rms_est = [0.003, 0.017, 0.012, 0.068] against about 0.1 each
    exact = make_filtered(make_constant(0.0), plant, paper_sensor_noise(),
                          friction="exact")
    rms_est = np.sqrt(np.mean((_estimates(exact, ys)[late] - states[late]) ** 2,
                              axis=0))
    assert np.all(rms_est[[0, 2]] < 0.2 * rms_meas[[0, 2]]), rms_est
    assert rms_est[1] < 0.3 * rms_meas[1], rms_est
    assert rms_est[3] < 0.85 * rms_meas[3], rms_est
    # the default smooth Coulomb term costs some cart-velocity accuracy on this
    # plant (measured [0.007, 0.047, 0.013, 0.067]) and still removes most noise
    smooth = make_filtered(make_constant(0.0), plant, paper_sensor_noise())
    rms_est = np.sqrt(np.mean((_estimates(smooth, ys)[late] - states[late]) ** 2,
                              axis=0))
    assert np.all(rms_est[[0, 2]] < 0.2 * rms_meas[[0, 2]]), rms_est
    assert rms_est[1] < 0.6 * rms_meas[1], rms_est


def test_jit_equals_eager_and_no_retrace():
    @jax.jit
    @chex.assert_max_traces(n=1)
    def run(c, ys):
        return _estimates(c, ys)

    _, ys = _swing(nominal(), n=20)
    for mass in (1.06, 1.2):  # new models, same structure: no retrace
        c = make_filtered(make_constant(0.5), nominal().replace(cart_mass=mass),
                          paper_sensor_noise())
        np.testing.assert_allclose(run(c, ys), _estimates(c, ys), rtol=1e-5,
                                   atol=1e-6)


def test_batch_of_filters_vmaps_like_a_loop():
    plants = sample_params(jax.random.key(3), n=3)
    gains = jnp.array([[1.0, 2.0, 30.0, 4.0]] * 3) * jnp.array([[1.0], [1.5], [2.0]])

    def build(p, g):
        return make_filtered(make_linear_feedback(g), p, paper_sensor_noise())

    batch = build(plants, gains)
    assert batch.data.process_covariance.shape == (3, 4, 4)
    _, ys = _swing(nominal(), n=10)
    got = jax.vmap(_estimates, in_axes=(0, None))(batch, ys)
    for i in range(3):
        p = jax.tree_util.tree_map(lambda v, i=i: v[i], plants)
        np.testing.assert_allclose(got[i], _estimates(build(p, gains[i]), ys),
                                   rtol=1e-5, atol=1e-6)


def test_grad_of_the_force_matches_finite_differences(x64):
    c = make_filtered(make_linear_feedback(jnp.array([-4.5, -6.3, -49.6, -10.9])),
                      nominal(), paper_sensor_noise(), friction="smooth")
    ys = jnp.array([[0.01, 0.05, 0.1, 0.2], [0.02, 0.1, 0.08, 0.1],
                    [0.03, 0.12, 0.05, -0.1]])

    def last_force(ys):
        s, f = c.init(KEY), 0.0
        for y in ys:
            f, s = c.act(s, y, KEY)
        return f

    g = jax.grad(last_force)(ys)
    eps = 1e-6
    fd = np.zeros(ys.shape)
    for idx in np.ndindex(ys.shape):
        d = jnp.zeros(ys.shape).at[idx].set(eps)
        fd[idx] = (last_force(ys + d) - last_force(ys - d)) / (2 * eps)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-8)


def test_bad_inputs():
    ctrl, model, real = make_constant(0.0), nominal(), paper_sensor_noise()
    with pytest.raises(TypeError, match="Controller"):
        make_filtered(lambda o: 0.0, model, real)
    with pytest.raises(TypeError, match="CartPoleParams"):
        make_filtered(ctrl, {"cart_mass": 1.0}, real)
    with pytest.raises(TypeError, match="Realism"):
        make_filtered(ctrl, model, 0.01)
    with pytest.raises(ValueError, match="variance > 0"):
        make_filtered(ctrl, model, Realism())
    for name in ("sigma_cart", "sigma_pole"):
        for bad in (-1.0, float("nan"), (1.0, 2.0)):
            with pytest.raises(ValueError, match=name):
                make_filtered(ctrl, model, real, **{name: bad})
    for bad in (0.0, -0.01, float("inf")):
        with pytest.raises(ValueError, match="sensor_period"):
            make_filtered(ctrl, model, real, sensor_period=bad)
    with pytest.raises(ValueError, match="whole multiple"):
        make_filtered(ctrl.replace(period=0.015), model, real)
    with pytest.raises(ValueError, match="friction"):
        make_filtered(ctrl, model, real, friction="coulomb")
    for bad in (0.0, -0.5, float("nan"), "0.5"):
        with pytest.raises(ValueError, match="smoothing"):
            make_filtered(ctrl, model, real, smoothing=bad)
    grid = stack_params([stack_params([model, model])] * 2)
    with pytest.raises(ValueError, match="batch"):
        make_filtered(ctrl, grid, real)


def test_filter_state_is_the_documented_pytree():
    c = make_filtered(make_constant(0.0), nominal(), paper_sensor_noise())
    s = c.init(KEY)
    assert isinstance(s, FilterState)
    assert s.estimate.shape == (4,) and s.covariance.shape == (4, 4)
    assert not bool(s.started)
