"""Pieces of issue 17 against independent references: angle unwrapping, the rig's
force map, the excitation selection, Savitzky-Golay weights, the validation
simulator, the per-equation residual, jit/vmap of the free-swing core."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.signal import savgol_coeffs

from jaxpole.integrate import step
from jaxpole.params import CartPoleParams, xi
from jaxpole.sysid import free, plant_for, status, validate
from jaxpole.sysid import io as sio
from jaxpole.sysid.inertial import informative
from jaxpole.sysid.validate import derivative_ls, savgol_coefficients

pytestmark = pytest.mark.usefixtures("x64_module")


def test_unwrap_angle_removes_wraps_and_rewrapping_gives_the_input():
    true = np.linspace(0.0, 40.0, 2001)  # 6+ turns, 0.02 rad per sample
    wrapped = np.remainder(true + np.pi, 2 * np.pi) - np.pi
    got = sio.unwrap_angle(wrapped)
    np.testing.assert_allclose(got, true, atol=1e-12)
    np.testing.assert_allclose(np.remainder(got + np.pi, 2 * np.pi) - np.pi,
                               wrapped, atol=1e-12)


def test_rig_force_map_has_no_offset_while_the_drive_is_off():
    pwm = np.array([0.0, 0.0005, -0.0005, 0.001, 0.0011, 0.1, -0.1])
    f = sio.pwm_to_force(pwm, 11.1666666666, -0.22222222)
    # by hand: M1 PWM + M0 while |PWM| > 0.001, else 0
    np.testing.assert_allclose(f, [0, 0, 0, 0, 0.0122833 - 0.2222222,
                                   1.1166667 - 0.2222222, -1.1166667 - 0.2222222],
                               atol=1e-6)


def test_real_free_swing_logs_read_with_zero_force_and_continuous_angle(
        shared_data_dir):
    import os

    tr = sio.read_complexpendulum(os.path.join(shared_data_dir, "complexpendulum",
                                               "FreeFallHold.csv"))
    assert np.all(tr.force == 0) and np.all(tr.pwm == 0)
    assert np.max(np.abs(np.diff(tr.theta))) < 0.5  # 88 wraps in the file
    assert tr.theta[0] == pytest.approx(-0.0383495196971411)
    # the logged 310 rad/s at the first sample is a wrap artefact: replaced
    assert np.max(np.abs(tr.theta_dot)) < np.pi / 0.01
    assert tr.theta_dot[0] == 0.0


def test_informative_by_hand():
    q = 0.01
    t = 0.01 * np.arange(200)
    theta = np.zeros(200)
    theta[100:] = q * np.arange(100)  # rises by one quantum per sample from t = 1 s
    got = np.asarray(informative(t, jnp.asarray(theta), min_excitation=20,
                                 quantum=q))
    # window +-25 samples: span >= 20 quanta once the window holds 20 rising steps
    span = np.array([theta[max(0, i - 25):i + 26].max()
                     - theta[max(0, i - 25):i + 26].min() for i in range(200)])
    np.testing.assert_array_equal(got, span >= 20 * q - 1e-12)
    assert not got[:95].any() and got[120:].all()
    # the quantum estimated from the data is the smallest step
    np.testing.assert_array_equal(
        np.asarray(informative(t, jnp.asarray(theta), min_excitation=20)), got)


@pytest.mark.parametrize("deriv", [0, 1, 2])
def test_savgol_weights_match_scipy(deriv):
    h = 0.01
    ours = savgol_coefficients(11, 3, deriv, h)
    theirs = savgol_coeffs(11, 3, deriv=deriv, delta=h, use="dot")
    np.testing.assert_allclose(ours, theirs, rtol=1e-9, atol=1e-9)


def test_derivative_ls_on_an_exact_eq4_motion():
    """On an analytic motion consistent with Eq. (4) (force computed from the
    accelerations, the pole's angle by fine RK4) the baseline returns xi up to the
    Savitzky-Golay truncation error."""
    plant = CartPoleParams(coulomb_friction=0.0, viscous_friction=0.0)
    M, m, l, J, g = (plant.cart_mass, plant.pole_mass, plant.pole_com,
                     plant.pole_inertia, plant.gravity)
    t = 0.01 * np.arange(400)
    x = 0.05 * np.sin(1.3 * t)
    xd, xdd = 0.05 * 1.3 * np.cos(1.3 * t), -0.05 * 1.69 * np.sin(1.3 * t)
    # pole equation solved for th given x: integrate th_dd = (mgl sin - ml cos xdd)/I
    th, thd = np.zeros_like(t), np.zeros_like(t)
    th[0], thd[0] = np.pi - 0.3, 0.0
    for k in range(t.size - 1):  # fine RK4 of the pole with x(t) given
        def f(tt, s):
            a = -0.05 * 1.69 * np.sin(1.3 * tt)
            return np.array([s[1], (m * g * l * np.sin(s[0]) - m * l * np.cos(s[0]) * a)
                             / (J + m * l * l)])
        s, hh = np.array([th[k], thd[k]]), 0.001
        for j in range(10):
            tt = t[k] + j * hh
            k1 = f(tt, s)
            k2 = f(tt + hh / 2, s + hh / 2 * k1)
            k3 = f(tt + hh / 2, s + hh / 2 * k2)
            k4 = f(tt + hh, s + hh * k3)
            s = s + hh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        th[k + 1], thd[k + 1] = s
    thdd = (m * g * l * np.sin(th) - m * l * np.cos(th) * xdd) / (J + m * l * l)
    force = (M + m) * xdd + m * l * (np.cos(th) * thdd - np.sin(th) * thd**2)
    del xd
    args = (jnp.asarray(t), jnp.asarray(x), jnp.asarray(th), jnp.asarray(force))
    got, rel = derivative_ls(*args, window=5)
    np.testing.assert_allclose(np.asarray(got), np.asarray(xi(plant)), rtol=5e-3)
    assert np.all(np.asarray(rel) < 1e-2)
    # the default 11-sample window smooths more: its truncation bias on this
    # 6 rad/s swing is 1.4 % in ml (measured), the price of its noise rejection
    got11, _ = derivative_ls(*args)
    np.testing.assert_allclose(np.asarray(got11), np.asarray(xi(plant)), rtol=0.02)


def test_validate_is_zero_at_the_truth_and_hold_error_by_hand():
    plant = CartPoleParams()
    rng = np.random.default_rng(0)
    force = np.repeat(rng.uniform(-4, 4, 40), 10)  # 4 s, piecewise constant
    s = jnp.array([0.0, 0.0, np.pi - 0.5, 0.0])
    states = [s]
    one = jax.jit(lambda s, f: step(plant, s, f, 0.01))
    for f in force[:-1]:
        s = one(s, f)
        states.append(s)
    states = np.asarray(jnp.stack(states))
    t = 0.01 * np.arange(force.size)
    model = plant_for(xi(plant), plant.coulomb_friction, plant.viscous_friction)
    v = validate(model, t, states, force, horizons=(0.2, 0.5, 1.0), stride=0.1)
    assert np.all(np.asarray(v.x_rms) < 1e-9) and np.all(np.asarray(v.theta_rms)
                                                          < 1e-9)
    starts = np.arange(0, t.size - 100 - 1, 10)
    hold = np.sqrt(np.mean((states[starts + 50, 2] - states[starts, 2]) ** 2))
    np.testing.assert_allclose(float(v.hold_theta_rms[1]), hold, rtol=1e-12)
    assert int(v.n_starts) == starts.size
    # a wrong model predicts worse
    bad = plant_for(np.asarray(xi(plant)) * [1.3, 1.0, 1.0], 2.04, 4.26)
    vb = validate(bad, t, states, force, horizons=(0.5,))
    assert float(vb.x_rms[0]) > 1e-3


def test_validate_rejects_a_log_shorter_than_the_horizon():
    t = 0.01 * np.arange(50)
    with pytest.raises(ValueError, match="shorter than the longest validation"):
        validate(plant_for(xi(CartPoleParams()), 0.0, 0.0), t, np.zeros((50, 4)),
                 np.zeros(50))


def test_free_swing_core_jit_equals_eager_and_vmap_equals_loop():
    plant = CartPoleParams(coulomb_friction=1e3)
    s = jnp.array([0.0, 0.0, 0.4, 0.0])

    @jax.jit
    def swing(s):  # the log: 300 steps of the held-cart swing (scanned, not a loop)
        def body(s, _):
            s = step(plant, s, 0.0, 0.01)
            return s, s

        return jnp.concatenate([s[None], jax.lax.scan(body, s, None, length=300)[1]])

    traj = swing(s)
    t = 0.01 * jnp.arange(traj.shape[0])
    eager = free.identify_free_swing_arrays(t, traj[:, 0], traj[:, 2])
    jitted = jax.jit(free.identify_free_swing_arrays)(t, traj[:, 0], traj[:, 2])
    np.testing.assert_allclose(float(eager.length), float(jitted.length), rtol=1e-12)
    thetas = jnp.stack([traj[:, 2], traj[:, 2] + 2 * jnp.pi])
    batch = jax.jit(jax.vmap(
        lambda th: free.identify_free_swing_arrays(t, traj[:, 0], th)))(thetas)
    np.testing.assert_allclose(np.asarray(batch.length), float(eager.length),
                               rtol=1e-9)
    assert int(eager.pole_status) == status.OK
    # a NaN in the log gives a status, not a number
    bad = free.identify_free_swing_arrays(t, traj[:, 0], traj[:, 2].at[5].set(jnp.nan))
    assert int(bad.pole_status) == status.NONFINITE
