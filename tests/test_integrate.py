import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from jaxpole.dynamics import horizontal_momentum, total_energy
from jaxpole.integrate import step
from jaxpole.params import CartPoleParams
from jaxpole.testing.numpy_plant import rk4 as np_rk4


def _rollout(p, s0, force, dt, n, **kw):
    def body(s, _):
        s = step(p, s, force, dt, **kw)
        return s, s

    _, traj = jax.lax.scan(body, jnp.asarray(s0), None, length=n)
    return traj


def test_rk4_step_matches_numpy_rk4(x64):
    p = CartPoleParams()
    pd = {k: float(v) for k, v in p.asdict().items()}
    s0 = [0.01, 0.2, 2.5, -1.0]
    for friction in ("none", "exact"):
        got = step(p, jnp.array(s0), 1.7, 0.02, substeps=4, friction=friction)
        want = np_rk4(pd, s0, 1.7, 0.02, friction, n=4)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-14)


def test_energy_and_momentum_conserved_frictionless(x64):
    # Issue 2: frictionless, zero force, RK4, dt = 0.01, 10 s: drift below 1e-6.
    p = CartPoleParams()
    # a large swing of a moving cart, total energy well away from zero (-0.19 J)
    s0 = jnp.array([0.0, 0.3, 2.8, 2.0])
    traj = jax.jit(lambda s: _rollout(p, s, 0.0, 0.01, 1000, friction="none"))(s0)
    e = total_energy(p, traj)
    e0 = total_energy(p, s0)
    assert float(jnp.max(jnp.abs(e - e0)) / jnp.abs(e0)) < 1e-6
    mom = horizontal_momentum(p, traj)
    mom0 = horizontal_momentum(p, s0)
    assert float(jnp.max(jnp.abs(mom - mom0)) / jnp.abs(mom0)) < 1e-6


def test_energy_drift_is_visible_with_euler(x64):
    # the conservation test can fail: forward Euler gains energy at the same dt
    p = CartPoleParams()
    s0 = jnp.array([0.0, 0.3, 2.0, 1.5])
    traj = _rollout(p, s0, 0.0, 0.01, 1000, friction="none", method="euler")
    rel = jnp.abs(total_energy(p, traj[-1]) - total_energy(p, s0)) / jnp.abs(
        total_energy(p, s0)
    )
    assert float(rel) > 1e-3


@pytest.mark.parametrize(
    "method,order", [("euler", 1), ("semi_implicit", 1), ("rk4", 4)]
)
def test_convergence_order(x64, method, order):
    p = CartPoleParams()
    s0 = jnp.array([0.0, 0.2, 2.5, 0.5])
    t_end = 1.0
    ref = _rollout(p, s0, 0.8, t_end / 4096, 4096, friction="none", method="rk4")[-1]
    errs = []
    for n in (50, 100, 200, 400) if order == 4 else (400, 800, 1600, 3200):
        traj = _rollout(p, s0, 0.8, t_end / n, n, friction="none", method=method)
        errs.append(float(jnp.linalg.norm(traj[-1] - ref)))
    rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    np.testing.assert_allclose(rates, order, atol=0.15)


def test_substeps_equal_smaller_steps(x64):
    p = CartPoleParams()
    s0 = jnp.array([0.0, 0.2, 2.5, 0.5])
    a = step(p, s0, 1.0, 0.02, substeps=4, friction="smooth")
    b = _rollout(p, s0, 1.0, 0.005, 4, friction="smooth")[-1]
    np.testing.assert_allclose(a, b, rtol=1e-13)


def test_stick_below_coulomb_stays_at_rest(x64):
    p = CartPoleParams()  # Fc = 2.04 N
    hanging = jnp.array([0.0, 0.0, jnp.pi, 0.0])
    traj = _rollout(p, hanging, 2.0, 0.01, 300, friction="exact")
    assert float(jnp.max(jnp.abs(traj[:, :2]))) == 0.0


def test_slip_above_coulomb_initial_acceleration(x64):
    # With the pole hanging at rest the coupled Eq. (4) gives
    # x_dd = (F - Fc)(J + ml^2) / Xi; for a vanishing pole, (F - Fc) / (M + m).
    hanging = jnp.array([0.0, 0.0, jnp.pi, 0.0])
    p = CartPoleParams()
    dt = 1e-5
    acc = float(step(p, hanging, 5.0, dt, friction="exact")[1]) / dt
    a, b, d = 1.18, 0.0264, 0.007744
    assert acc == pytest.approx((5.0 - 2.04) * d / (a * d - b * b), rel=1e-4)
    light = CartPoleParams(pole_mass=1e-9)
    acc = float(step(light, hanging, 5.0, dt, friction="exact")[1]) / dt
    assert acc == pytest.approx((5.0 - 2.04) / (1.06 + 1e-9), rel=1e-4)


def test_moving_cart_stops_and_never_reverses_through_friction(x64):
    p = CartPoleParams()
    s0 = jnp.array([0.0, 0.5, jnp.pi, 0.0])
    for dt in (0.01, 0.02, 0.05):
        traj = _rollout(p, s0, 0.0, dt, int(2.0 / dt), friction="exact")
        v = traj[:, 1]
        assert float(jnp.min(v)) >= 0.0
        assert float(v[-1]) == 0.0  # came to rest, and stays (|hold| <= Fc)
        x = traj[:, 0]
        assert float(jnp.min(jnp.diff(x))) >= 0.0


def test_exact_friction_decelerates_like_hand_calculation(x64):
    # light pole: (M+m) v_dot = -Fc - k v, so v(t) = (v0 + Fc/k) e^{-kt/(M+m)} - Fc/k
    p = CartPoleParams(pole_mass=1e-9)
    s0 = jnp.array([0.0, 0.5, jnp.pi, 0.0])
    traj = _rollout(p, s0, 0.0, 0.001, 50, friction="exact")
    t = 0.05
    mass, fc, k = 1.06, 2.04, 4.26
    want = (0.5 + fc / k) * np.exp(-k * t / mass) - fc / k
    assert float(traj[-1, 1]) == pytest.approx(want, rel=1e-6)


def test_jit_eager_vmap_loop(x64):
    plants = CartPoleParams().broadcast(5).replace(cart_mass=jnp.linspace(0.9, 1.3, 5))
    s0 = jnp.tile(jnp.array([0.0, 0.1, 2.0, 0.0]), (5, 1))
    f = lambda p, s: step(p, s, 3.0, 0.02, substeps=2)  # noqa: E731
    batched = jax.jit(jax.vmap(f))(plants, s0)
    loop = jnp.stack(
        [f(CartPoleParams(cart_mass=float(m)), s0[0]) for m in plants.cart_mass]
    )
    np.testing.assert_allclose(batched, loop, rtol=1e-13)
    np.testing.assert_allclose(
        f(CartPoleParams(), s0[0]), jax.jit(f)(CartPoleParams(), s0[0]), rtol=1e-13
    )


def test_grad_of_100_step_rollout_equals_finite_differences(x64):
    def final_x(cart_mass, k, theta0, force):
        p = CartPoleParams(cart_mass=cart_mass, viscous_friction=k)
        s0 = jnp.array([0.0, 0.0, theta0, 0.0])
        traj = _rollout(p, s0, force, 0.01, 100, friction="smooth")
        return traj[-1, 0] + traj[-1, 2]

    check_grads(
        final_x,
        (1.06, 4.26, 3.0, 4.0),
        order=1,
        modes=("rev",),
        eps=1e-6,
        atol=1e-5,
        rtol=1e-5,
    )


def test_no_retracing_with_new_parameters():
    @jax.jit
    @chex.assert_max_traces(n=1)
    def f(p, s, dt):
        return step(p, s, 1.0, dt)

    chex.clear_trace_counter()
    s = jnp.array([0.0, 0.1, 0.5, 0.0])
    for m, dt in ((1.0, 0.01), (1.1, 0.02), (1.4, 0.005)):
        f(CartPoleParams(cart_mass=m, viscous_friction=m), s, dt).block_until_ready()


def test_bad_static_arguments():
    p, s = CartPoleParams(), jnp.zeros(4)
    with pytest.raises(ValueError, match="method must be one of"):
        step(p, s, 0.0, 0.01, method="rk45")
    with pytest.raises(ValueError, match="substeps"):
        step(p, s, 0.0, 0.01, substeps=0)
    with pytest.raises(ValueError, match="friction"):
        step(p, s, 0.0, 0.01, friction="dry")


@pytest.mark.parametrize("friction", ["smooth", "exact"])
def test_advance_on_components_equals_step(friction):
    """`advance` (the state as four components, as `simulate` carries it) gives the
    bits of `step`, with sub-steps too."""
    from jaxpole.integrate import advance

    plant = CartPoleParams()
    state = jnp.array([0.1, 0.0, 2.5, -1.0])
    kw = dict(method="rk4", substeps=3, friction=friction, smoothing=0.01)
    want = jax.jit(lambda s: step(plant, s, 1.5, 0.01, **kw))(state)
    got = jax.jit(lambda s: advance(plant, tuple(s), 1.5, 0.01, **kw))(state)
    np.testing.assert_array_equal(jnp.stack(got), want)
