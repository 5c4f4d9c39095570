"""Equations of motion of the cart-pole (Eq. 4) with cart friction (Eq. 5); energies.

State ``[x, x_dot, theta, theta_dot]`` [m, m/s, rad, rad/s], theta = 0 upright;
force ``F`` [N] on the cart, ``F_f`` the friction of Eq. (5):

    [[M+m,        ml cos(th)], [[x_dd ],    [[F - F_f + ml th_d^2 sin(th)],
     [ml cos(th), J+ml^2    ]]  [th_dd]] =   [mgl sin(th)                ]]

Friction (static ``friction``): ``"none"``; ``"smooth"``, ``k x_d + F_c tanh(x_d /
v_s)``, differentiable (``smoothing`` = v_s, 0.01 m/s; RK4 needs about ``dt < 2.8 v_s
(M+m) / F_c``); ``"exact"``, stick-slip: a cart at rest stays at rest while the force
needed to hold it is at most F_c, else ``k x_d + F_c sign(x_d)``. `jaxpole.integrate`
freezes the Coulomb direction over a sub-step and stops a cart whose velocity would
change sign, so friction never reverses it."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxpole.params import CartPoleParams

FRICTION_MODES = ("none", "smooth", "exact")
DEFAULT_SMOOTHING = 0.01  # [m/s], velocity scale of the smooth Coulomb term


# Range reduction by pi/2 (Cody-Waite: pi/2 split into parts whose products with the
# quadrant number k are exact, for |k| < 2^12 in float32 (12-bit parts), 2^20 in
# float64) and minimax polynomials on [-pi/4, pi/4]: float32 those of Cephes'
# sinf/cosf, float64 those of fdlibm's __kernel_sin/__kernel_cos.
_PIO2_F32 = (1.57080078125, -4.453584551811218e-06, -8.706138032721356e-10,
             6.223371969669989e-14)
_SIN_F32 = (-1.6666654611e-1, 8.3321608736e-3, -1.9515295891e-4)
_COS_F32 = (4.166664568298827e-2, -1.388731625493765e-3, 2.443315711809948e-5)
_PIO2_F64 = (1.57079632673412561417e00, 6.07710050630396597660e-11,
             2.02226624879595063154e-21)
_SIN_F64 = (-1.66666666666666324348e-01, 8.33333333332248946124e-03,
            -1.98412698298579493134e-04, 2.75573137070700676789e-06,
            -2.50507602534068634195e-08, 1.58969099521155010221e-10)
_COS_F64 = (4.16666666666666019037e-02, -1.38888888888741095749e-03,
            2.48015872894767294178e-05, -2.75573143513906633035e-07,
            2.08757232129817482790e-09, -1.13596475577881948265e-11)


def _horner(z, coefs):
    acc = coefs[-1]
    for c in coefs[-2::-1]:
        acc = c + z * acc
    return acc


def _sincos_impl(x):
    wide = x.dtype == jnp.float64
    x = x if wide else x.astype(jnp.float32)
    pio2 = _PIO2_F64 if wide else _PIO2_F32
    k = jnp.round(x * (2.0 / jnp.pi))
    r = x
    for part in pio2:
        r = r - k * part
    z = r * r
    sin_r = r + r * z * _horner(z, _SIN_F64 if wide else _SIN_F32)
    # cos r = 1 - z/2 + z^2 P(z), summed as fdlibm does to keep the last bit
    half = 0.5 * z
    w = 1.0 - half
    tail = z * z * _horner(z, _COS_F64 if wide else _COS_F32)
    cos_r = w + (((1.0 - w) - half) + tail)
    q = k - 4.0 * jnp.floor(0.25 * k)  # quadrant 0..3, in floats (no int overflow)
    swap = (q == 1.0) | (q == 3.0)
    s = jnp.where(swap, cos_r, sin_r)
    c = jnp.where(swap, sin_r, cos_r)
    s = jnp.where(q >= 2.0, -s, s)
    c = jnp.where((q == 1.0) | (q == 2.0), -c, c)
    return s, c


@jax.custom_jvp
def sincos(theta):
    """``(sin theta, cos theta)`` of a float array, as used by the equations of motion.

    XLA's CPU backend evaluates ``jnp.sin`` / ``jnp.cos`` one element at a time
    (about 5 ns per element each); this vectorises (range reduction by pi/2 and
    minimax polynomials, pure arithmetic XLA fuses into the surrounding step) and is
    within 3 ulp (and 1 eps absolute) of the correctly rounded values for
    ``|theta| <= 1e5`` rad (float32; ``4096 pi / 2`` = 6434 rad where XLA does not
    fuse the reduction's multiply-adds, as under ``JAX_DISABLE_MOST_OPTIMIZATIONS``)
    or ``1.6e6`` rad (float64); beyond that the error grows with ``|theta|`` as the
    representation error of ``theta`` itself does. Non-finite in, NaN out. Its
    derivative is the exact one, ``(cos, -sin)``.
    """
    theta = jnp.asarray(theta)
    if not jnp.issubdtype(theta.dtype, jnp.floating):
        theta = theta.astype(jnp.result_type(float))
    s, c = _sincos_impl(theta)
    return s.astype(theta.dtype), c.astype(theta.dtype)


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (theta,), (dtheta,) = primals, tangents
    s, c = sincos(theta)
    return (s, c), (c * dtheta, -s * dtheta)


def check_friction_mode(friction: str) -> str:
    if friction not in FRICTION_MODES:
        raise ValueError(f"friction must be one of {FRICTION_MODES}, got {friction!r}")
    return friction


def check_state(state) -> jax.Array:
    state = jnp.asarray(state)
    if not jnp.issubdtype(state.dtype, jnp.floating):
        state = state.astype(jnp.result_type(float))
    if state.shape[-1:] != (4,):
        raise ValueError(
            "state must have shape (..., 4) = [x, x_dot, theta, theta_dot], "
            f"got shape {state.shape}"
        )
    return state


def _unbatched(params: CartPoleParams, state: jax.Array) -> None:
    if state.ndim != 1:
        raise ValueError(
            f"expected one state of shape (4,), got {state.shape}; "
            "batch with jax.vmap at the call site"
        )


def friction_force(
    params: CartPoleParams,
    x_dot,
    *,
    friction: str = "smooth",
    smoothing: float = DEFAULT_SMOOTHING,
):
    """Sliding cart friction ``k x_d + F_c sgn(x_d)`` [N] (Eq. 5, second branch).

    ``"smooth"`` replaces sgn by ``tanh(x_d / smoothing)``; ``"exact"`` uses sign (0 at
    rest: the stick branch is handled by `derivative`); ``"none"`` returns 0.
    """
    check_friction_mode(friction)
    if friction == "none":
        return jnp.zeros_like(x_dot)
    k, fc = params.viscous_friction, params.coulomb_friction
    if friction == "smooth":
        return k * x_dot + fc * jnp.tanh(x_dot / smoothing)
    return k * x_dot + fc * jnp.sign(x_dot)


def _solve(params, cos_t, rhs_x, rhs_t, stuck=None):
    """Solve the 2x2 system of Eq. (4) in closed form.

    ``x_dd`` by Cramer's rule, then ``th_dd`` from the pole row,
    ``th_dd = (rhs_t - ml cos(th) x_dd) / (J + ml^2)``, which also covers a stuck cart
    (``x_dd = 0``) without a second solve.
    """
    M, m, l, J = (
        params.cart_mass,
        params.pole_mass,
        params.pole_com,
        params.pole_inertia,
    )
    a, b, d = M + m, m * l * cos_t, J + m * l**2
    x_dd = (d * rhs_x - b * rhs_t) / (a * d - b * b)
    if stuck is not None:
        x_dd = jnp.where(stuck, 0.0, x_dd)
    return x_dd, (rhs_t - b * x_dd) / d


def _holding_force(params, sin_t, cos_t, drive, gravity_torque):
    """Friction needed to hold the cart still (x_dd = 0), from both rows of Eq. (4)."""
    ml = params.pole_mass * params.pole_com
    th_dd_fixed = gravity_torque / (params.pole_inertia + ml * params.pole_com)
    return drive - ml * cos_t * th_dd_fixed, th_dd_fixed


def coulomb_direction(params: CartPoleParams, state, force) -> jax.Array:
    """Direction of the cart's sliding under exact stick-slip friction: -1, 0 or +1.

    ``sign(x_dot)`` when moving; at rest, 0 while the cart sticks
    (``|F_hold| <= F_c``) and ``sign(F_hold)`` as it breaks away.
    """
    th, th_dot = state[2], state[3]
    sin_t, cos_t = sincos(th)
    ml = params.pole_mass * params.pole_com
    drive = force + ml * th_dot**2 * sin_t
    f_hold, _ = _holding_force(params, sin_t, cos_t, drive, ml * params.gravity * sin_t)
    at_rest_dir = jnp.where(
        jnp.abs(f_hold) <= params.coulomb_friction, 0.0, jnp.sign(f_hold)
    )
    return jnp.where(state[1] == 0.0, at_rest_dir, jnp.sign(state[1]))


def accelerations(
    params: CartPoleParams,
    state,
    force,
    *,
    friction: str = "smooth",
    smoothing: float = DEFAULT_SMOOTHING,
    direction=None,
):
    """``(x_dd, th_dd)`` [m/s^2, rad/s^2] of Eq. (4) with friction (see module doc).

    Args:
      params: one plant (scalar leaves).
      state: ``(4,)``; force: scalar [N], the force on the cart before friction.
      friction: static, one of ``"none"``, ``"smooth"``, ``"exact"``.
      direction: ``"exact"`` only: a fixed Coulomb direction (-1, 0 = stuck, +1), as the
        integrators freeze it over a step; None evaluates `coulomb_direction` here.
    """
    check_friction_mode(friction)
    th, th_dot = state[2], state[3]
    m, l, g = params.pole_mass, params.pole_com, params.gravity
    sin_t, cos_t = sincos(th)
    ml = m * l
    drive = force + ml * th_dot**2 * sin_t  # cart row of Eq. (4), friction aside
    gravity_torque = ml * g * sin_t
    if friction != "exact":
        f_f = friction_force(params, state[1], friction=friction, smoothing=smoothing)
        return _solve(params, cos_t, drive - f_f, gravity_torque)

    if direction is None:
        direction = coulomb_direction(params, state, force)
    f_slide = params.viscous_friction * state[1] + params.coulomb_friction * direction
    return _solve(
        params, cos_t, drive - f_slide, gravity_torque, stuck=direction == 0.0
    )


def derivative(
    params: CartPoleParams,
    state,
    force,
    *,
    friction: str = "smooth",
    smoothing: float = DEFAULT_SMOOTHING,
    direction=None,
) -> jax.Array:
    """Continuous-time state derivative of Eq. (4) with cart friction (Eq. 5).

    Args:
      params: one plant (`CartPoleParams` with scalar leaves).
      state: ``[x, x_dot, theta, theta_dot]``, shape ``(4,)``.
      force: scalar force on the cart [N] (the rollout applies the force bound).
      friction: static; ``"none"``, ``"smooth"`` (default, differentiable) or
        ``"exact"`` (stick-slip). See the module docstring.
      smoothing: velocity scale [m/s] of the smooth Coulomb term.
      direction: ``"exact"`` only, a frozen Coulomb direction (see `accelerations`).
    Returns:
      ``[x_dot, x_dd, theta_dot, theta_dd]``, shape ``(4,)``.
    Pure, jittable, differentiable in every argument; batch with ``jax.vmap``.
    """
    state = check_state(state)
    _unbatched(params, state)
    x_dd, th_dd = accelerations(
        params,
        state,
        force,
        friction=friction,
        smoothing=smoothing,
        direction=direction,
    )
    return jnp.stack([state[1], x_dd, state[3], th_dd])


def pseudo_inertia(params: CartPoleParams, theta):
    """Delta of Eq. (27): ``J + ml^2 - (ml cos th)^2 / (M+m)`` [kg m^2]."""
    M, m, l, J = (
        params.cart_mass,
        params.pole_mass,
        params.pole_com,
        params.pole_inertia,
    )
    return J + m * l**2 - (m * l * jnp.cos(theta)) ** 2 / (M + m)


def pseudo_energy(params: CartPoleParams, state) -> jax.Array:
    """Pseudo-energy of Eq. (28): ``E_p = Delta th_d^2 / 2 + mgl (cos th - 1)`` [J].

    ``-2 mgl`` hanging at rest, 0 upright at rest. Along the frictionless dynamics
    ``dE_p/dt = -ml F th_d cos(th) / (M+m)`` (Eq. 29), F the net force on the cart.
    """
    th, th_dot = state[..., 2], state[..., 3]
    m, l, g = params.pole_mass, params.pole_com, params.gravity
    return 0.5 * pseudo_inertia(params, th) * th_dot**2 + m * g * l * (
        jnp.cos(th) - 1.0
    )


def kinetic_energy(params: CartPoleParams, state) -> jax.Array:
    """T of Eq. (3) [J]."""
    M, m, l, J = (
        params.cart_mass,
        params.pole_mass,
        params.pole_com,
        params.pole_inertia,
    )
    x_dot, th, th_dot = state[..., 1], state[..., 2], state[..., 3]
    return (
        0.5 * (M + m) * x_dot**2
        + 0.5 * (J + m * l**2) * th_dot**2
        + m * l * x_dot * th_dot * jnp.cos(th)
    )


def potential_energy(params: CartPoleParams, state) -> jax.Array:
    """V of Eq. (2): ``mgl cos th`` [J] (zero at the pivot's height)."""
    return params.pole_mass * params.gravity * params.pole_com * jnp.cos(state[..., 2])


def total_energy(params: CartPoleParams, state) -> jax.Array:
    """Total mechanical energy ``T + V`` [J] (Eqs. 2-3), conserved when F = F_f = 0."""
    return kinetic_energy(params, state) + potential_energy(params, state)


def horizontal_momentum(params: CartPoleParams, state) -> jax.Array:
    """Generalised momentum conjugate to x: ``(M+m) x_d + ml th_d cos th`` [kg m/s].

    Conserved when no external horizontal force acts (F = 0, no friction).
    """
    M, m, l = params.cart_mass, params.pole_mass, params.pole_com
    return (M + m) * state[..., 1] + m * l * state[..., 3] * jnp.cos(state[..., 2])


def wrap_angle(theta):
    """Wrap an angle [rad] to ``[-pi, pi)``."""
    return (theta + jnp.pi) % (2.0 * jnp.pi) - jnp.pi
