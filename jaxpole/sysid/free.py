"""Free swings (no drive): what the pendulum equation alone identifies.

With no force on the cart (``PWM = 0`` on the rig) Eq. (4) is homogeneous in the
masses, so ``xi`` has no scale: only ratios are identifiable. Dividing the pole row of
Eq. (4), with a viscous pivot damping ``d theta_d`` added (the rig's pole does damp),
by ``ml``:

    L th_dd + cos(th) x_dd - g sin(th) + c th_d = 0,
    L = (J + ml^2) / ml  [m],   c = d / ml  [m/s],

where ``L`` is the length of the equivalent simple pendulum (natural frequency
``sqrt(g / L)`` [rad/s] for small swings on a held cart). This holds whether the cart
is held (``x_dd = 0``) or free. When the cart moves, its row of Eq. (4) with
``F = 0``, divided by ``M+m``, adds

    x_dd + r (cos(th) th_dd - sin(th) th_d^2) + f_c sign(x_d) + f_v x_d = 0,
    r = ml / (M+m)  [m],   f_c = F_c / (M+m)  [m/s^2],   f_v = k / (M+m)  [1/s].

Both are fitted like `identify_inertial` (partial state-variable filtering,
Eq. 17-21, the same exact discretisation): the filtered pole row is
``H_1 ml + H_2 (J+ml^2) + d I[th_d] = 0`` with ``H`` of `regression`, so
``[L, c]`` solve ``[H_2, I[th_d]] [L, c] = -H_1`` by least squares; the cart row
gives ``[r, f_c, f_v]`` the same way (filter restarted at velocity reversals, where
Coulomb friction switches, and wherever the cart is at rest). Nothing absolute
(``M+m``, ``ml``, ``J+ml^2`` themselves) is identifiable from a free swing; with a
Coulomb friction ``F_c`` identified from pushes, ``M+m = F_c / f_c`` would be.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxpole.sysid import status as st
from jaxpole.sysid.inertial import (
    _filter_weights,
    central_difference,
    informative,
    regression,
    scaled_lstsq,
    unwrap,
)


@struct.dataclass
class FreeSwingResult:
    """Result of `identify_free_swing`.

    Attributes:
      length: ``L = (J+ml^2)/ml`` [m], the equivalent pendulum length.
      damping: ``c = d/ml`` [m/s], the pivot damping per ``ml``.
      frequency: ``sqrt(g/L)`` [rad/s], the small-swing natural frequency (held cart).
      pole_residual: relative residual of the pole equation (see
        `InertialResult.equation_residual`).
      pole_condition: column-scaled condition number of the pole regression.
      pole_status: int32 status of ``[L, c]``.
      ratio: ``r = ml/(M+m)`` [m] (NaN when the cart did not move).
      cart_friction: ``[F_c/(M+m), k/(M+m)]`` [m/s^2, 1/s].
      cart_residual, cart_condition: as for the pole, of the cart equation.
      cart_status: int32 status of ``[r, f_c, f_v]``; NOT_AVAILABLE for a held cart.
      cart_travel: range of the cart position [m].
      n_rows: pole regression rows used.
      pole_relative_std: ``(2,)`` relative standard errors of ``[L, c]``
        (`jaxpole.sysid.status.relative_std_error`); L's above
        ``max_relative_std`` makes the pole UNCERTAIN (c, often near 0, is not
        judged).
      cart_relative_std: ``(3,)`` the same of ``[r, f_c, f_v]``; r's above the
        threshold makes the cart UNCERTAIN (NaN when the cart did not move).
    """

    length: jax.Array
    damping: jax.Array
    frequency: jax.Array
    pole_residual: jax.Array
    pole_condition: jax.Array
    pole_status: jax.Array
    ratio: jax.Array
    cart_friction: jax.Array
    cart_residual: jax.Array
    cart_condition: jax.Array
    cart_status: jax.Array
    cart_travel: jax.Array
    n_rows: jax.Array
    pole_relative_std: jax.Array
    cart_relative_std: jax.Array

    @property
    def status(self):
        """Worst of the pole's and (when the cart moved) the cart's status."""
        cart = jnp.where(self.cart_status == st.NOT_AVAILABLE, st.OK, self.cart_status)
        return st.worst(self.pole_status, cart)


def _filter(t, signal, lam, reset, held):
    """``I[s](k)``: ``signal`` through ``1/(s + lam)`` as in `regression` (zero-order
    held when ``held``, else first-order hold), restarted where ``reset``."""
    decay, w0, w1, zoh = _filter_weights(lam, t[1] - t[0], "exact")

    def body(i, k):
        if held:
            i = decay * i + zoh * signal[k - 1]
        else:
            i = decay * i + w0 * signal[k - 1] + w1 * signal[k]
        i = jnp.where(reset[k], 0.0, i)
        return i, i

    _, out = jax.lax.scan(body, jnp.zeros((), signal.dtype), jnp.arange(1, t.shape[0]))
    return jnp.concatenate([jnp.zeros((1,), signal.dtype), out])


def _lstsq(a, b, w):
    coef = scaled_lstsq(a, b, w)
    res = (a @ coef - b) * w
    terms = jnp.concatenate([a * coef, b[:, None]], axis=1) * w[:, None]
    rel = jnp.linalg.norm(res) / jnp.maximum(jnp.linalg.norm(terms), 1e-300)
    return coef, rel, st.scaled_condition(a, w), st.relative_std_error(a, b, coef, w)


def identify_free_swing_arrays(t, x, theta, *, gravity=9.81, lam=10.0,
                               transient=None, weight=None, min_travel=2e-3,
                               max_relative_residual=0.1, max_condition=1e4,
                               max_relative_std=0.05):
    """Jittable core of `identify_free_swing`: positions ``(N,)`` only (the angle is
    unwrapped and both velocities are central differences of the positions).
    ``weight`` ``(N,)``: rows with 0 are left out (default all used)."""
    dtype = x.dtype
    lam = jnp.asarray(lam, dtype)
    transient = 1.0 / lam if transient is None else jnp.asarray(transient, dtype)
    theta = unwrap(theta)
    xd, thd = central_difference(t, x), central_difference(t, theta)
    states = jnp.stack([x, xd, theta, thd], axis=1)
    finite = jnp.all(jnp.isfinite(states))
    states = jnp.where(jnp.isfinite(states), states, 0.0)
    weight = jnp.ones_like(x) if weight is None else jnp.asarray(weight, dtype)
    n = t.shape[0]
    first = jnp.arange(n) == 0
    # pole: no friction, the filter runs through (only a weight gap restarts it)
    on = weight > 0
    starts = on & ~jnp.concatenate([jnp.zeros((1,), bool), on[:-1]])
    zero_f = jnp.zeros_like(x)
    H, _, age = regression(t, states, zero_f, lam=lam, gravity=gravity, reset=starts)
    i_thd = _filter(t, states[:, 3], lam, starts, held=False)
    use = (age >= transient) & on & ~first
    w = use.astype(dtype)
    a_pole = jnp.stack([H[:, 1, 2], i_thd], axis=1)
    (length, damping), rel_p, cond_p, sd_p = _lstsq(a_pole, -H[:, 1, 1], w)
    # a damping ratio c / (2 sqrt(g L)) below -1e-3 is an energy gain: non-physical
    # (an undamped pivot gives |ratio| ~ 1e-4 of noise either side of 0)
    phys = (length > 0) & (damping >= -2e-3 * jnp.sqrt(gravity * jnp.abs(length)))
    pole_status = st.worst(
        jnp.where(finite & jnp.isfinite(length) & jnp.isfinite(damping), st.OK,
                  st.NONFINITE),
        jnp.where(~jnp.isfinite(cond_p) | (cond_p > 1e12) | (jnp.sum(w) < 4),
                  st.RANK_DEFICIENT, st.OK),
        jnp.where(phys, st.OK, st.NONPHYSICAL),
        jnp.where(rel_p > max_relative_residual, st.POOR_FIT, st.OK),
        jnp.where(cond_p > max_condition, st.ILL_CONDITIONED, st.OK),
        jnp.where(sd_p[0] <= max_relative_std, st.OK, st.UNCERTAIN),
    )
    # cart: restart at reversals and rests (Coulomb friction switches there)
    sgn = jnp.sign(xd)
    reversal = jnp.concatenate([jnp.zeros((1,), bool),
                                (sgn[1:] != sgn[:-1]) | (sgn[1:] == 0)])
    reset_c = reversal | starts
    Hc, _, age_c = regression(t, states, zero_f, lam=lam, gravity=gravity,
                              reset=reset_c)
    i_sgn = _filter(t, sgn, lam, reset_c, held=True)
    i_xd = _filter(t, xd, lam, reset_c, held=False)
    use_c = (age_c >= transient) & on & ~first & (sgn != 0)
    w_c = use_c.astype(dtype)
    # H_00 (M+m) + H_01 ml = -F_c I[sgn] - k I[x_d]; divided by M+m:
    a_cart = jnp.stack([Hc[:, 0, 1], i_sgn, i_xd], axis=1)
    coef_c, rel_c, cond_c, sd_c = _lstsq(a_cart, -Hc[:, 0, 0], w_c)
    travel = jnp.max(x) - jnp.min(x)
    moved = travel >= min_travel
    cart_status = st.worst(
        jnp.where(jnp.all(jnp.isfinite(coef_c)), st.OK, st.NONFINITE),
        jnp.where(~jnp.isfinite(cond_c) | (cond_c > 1e12) | (jnp.sum(w_c) < 6),
                  st.RANK_DEFICIENT, st.OK),
        jnp.where((coef_c[0] > 0) & (coef_c[1] >= 0) & (coef_c[2] >= 0), st.OK,
                  st.NONPHYSICAL),
        jnp.where(rel_c > max_relative_residual, st.POOR_FIT, st.OK),
        jnp.where(cond_c > max_condition, st.ILL_CONDITIONED, st.OK),
        jnp.where(sd_c[0] <= max_relative_std, st.OK, st.UNCERTAIN),
    )
    cart_status = jnp.where(moved, cart_status, st.NOT_AVAILABLE)
    nan = jnp.asarray(jnp.nan, dtype)
    return FreeSwingResult(
        length=length, damping=damping,
        frequency=jnp.sqrt(gravity / jnp.where(length > 0, length, nan)),
        pole_residual=rel_p, pole_condition=cond_p, pole_status=pole_status,
        ratio=jnp.where(moved, coef_c[0], nan),
        cart_friction=jnp.where(moved, coef_c[1:], nan),
        cart_residual=jnp.where(moved, rel_c, nan),
        cart_condition=jnp.where(moved, cond_c, nan), cart_status=cart_status,
        cart_travel=travel, n_rows=jnp.sum(w), pole_relative_std=sd_p,
        cart_relative_std=jnp.where(moved, sd_c, nan))


_jitted = jax.jit(identify_free_swing_arrays)


def identify_free_swing(t, x, theta, *, gravity=9.81, lam=10.0, transient=None,
                        min_excitation=20.0, min_travel=2e-3,
                        max_relative_residual=0.1, max_condition=1e4,
                        max_relative_std=0.05, min_samples=20,
                        time_rtol=1e-3) -> FreeSwingResult:
    """Identify a free swing (no force on the cart) from the logged positions.

    Args:
      t: ``(N,)`` uniform sample times [s]. x: ``(N,)`` cart position [m] (constant
        for a held cart). theta: ``(N,)`` pole angle [rad], wrapped or not.
      gravity: g [m/s^2]. lam: filter constant [1/s]. transient: start-up rows to
        drop [s] (default ``1/lam``).
      min_excitation: rows where the pole moves by fewer angle quanta within 0.5 s
        are left out (`jaxpole.sysid.inertial.informative`; the pendulum at rest);
        None keeps every row.
      min_travel: a cart that moves less [m] counts as held (cart row NOT_AVAILABLE).
      max_relative_residual: POOR_FIT threshold of each equation (default 0.1).
      max_condition, max_relative_std: ILL_CONDITIONED and UNCERTAIN thresholds.
    Returns:
      `FreeSwingResult` (concrete). Only ratios are identifiable (module doc).
    Raises:
      ValueError for a bad time grid, NaN or mismatched lengths (naming them), or
      out-of-range options; TypeError for a non-numeric array or option.
    """
    st.check_time_grid(t, "t", min_samples=min_samples, rtol=time_rtol)
    n = np.asarray(t).shape[0]
    xs = st.check_signal(x, "x", n)
    th = st.check_signal(theta, "theta", n)
    opts = dict(
        gravity=st.check_number(gravity, "gravity", low=0.0, strict=True,
                                unit="m/s^2"),
        lam=st.check_number(lam, "lam", low=0.0, strict=True, unit="1/s"),
        min_travel=st.check_number(min_travel, "min_travel", low=0.0, unit="m"),
        max_relative_residual=st.check_number(
            max_relative_residual, "max_relative_residual", low=0.0, strict=True),
        max_condition=st.check_number(max_condition, "max_condition", low=1.0),
        max_relative_std=st.check_number(max_relative_std, "max_relative_std",
                                         low=0.0, strict=True))
    if transient is not None:
        opts["transient"] = st.check_number(transient, "transient", low=0.0,
                                            unit="s")
    t_j = jnp.asarray(np.asarray(t, float))
    weight = None
    if min_excitation:
        exc = st.check_number(min_excitation, "min_excitation", low=0.0, strict=True,
                              unit="angle quanta")
        weight = informative(np.asarray(t, float), jnp.asarray(th),
                             min_excitation=exc).astype(t_j.dtype)
    return _jitted(t_j, jnp.asarray(xs), jnp.asarray(th), weight=weight, **opts)


def free_swing_derivative_ls(t, x, theta, *, gravity=9.81, weight=None, window=11,
                             order=3):
    """The plain baseline for a free swing: Savitzky-Golay derivatives and least
    squares of the pole equation ``[th_dd, th_d] [L, c] = g sin th - cos th x_dd``
    (module doc). Returns ``(L, c, relative residual)``. Jittable (window, order
    static)."""
    from jaxpole.sysid.validate import savgol_rows

    theta, _, xdd, thd, thdd, w = savgol_rows(t, x, theta, weight=weight,
                                              window=window, order=order)
    a = jnp.stack([thdd, thd], axis=1)
    b = gravity * jnp.sin(theta) - jnp.cos(theta) * xdd
    (length, damping), rel, _, _ = _lstsq(a, b, w)
    return length, damping, rel
