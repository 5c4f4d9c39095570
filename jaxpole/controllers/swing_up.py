"""Energy swing-up on the pseudo-energy (Sec. 3.1, Eqs. 27-33) with log barriers.

    Delta = J+ml^2 - (ml cos th)^2 / (M+m),   E_p = Delta th_d^2 / 2 + ml g (cos th - 1)

from ``xi = [M+m, ml, J+ml^2]`` and g. Eq. (30), ``F = -sgn(th_d cos th) F_max``
while ``E_p < 0``, pumps energy in (Eq. 29); Eq. (33) adds the barriers of Eqs.
(31)-(32), ``F_x = k_x sgn(x) log(1 - |x| / x_max)`` and ``F_v = k_v sgn(v) log(1 -
|v| / v_max)``. Where the paper is silent: ``sgn(0) = +1`` (so the hanging rest is
not a fixed point); the pump is off for ``E_p >= 0`` while the barriers stay on
(``barriers_always``; False gives Eq. (33) literally); beyond the limits the
barrier's argument is clipped to ``1 - BARRIER_EPS``. The defaults (``k_x = 0.25 N``,
``x_max = 0.2 m`` = L, ``k_v = 3 N``, ``v_max = 1 m/s``) come from
``eval/sweep_defaults.py`` (``eval/README.md``)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxpole.controller import Controller
from jaxpole.controllers.lqr import _concrete, check_gravity, check_xi

BARRIER_EPS = 1e-6
DEFAULT_K_X = 0.25  # [N]
DEFAULT_K_V = 3.0  # [N]
DEFAULT_X_MAX = 0.2  # [m], = L (Remark 3)
DEFAULT_V_MAX = 1.0  # [m/s]


@struct.dataclass
class SwingUpData:
    """Swing-up parameters (all traced leaves; batch them for a batch of plants).

    Attributes:
      xi: ``(3,)`` identified ``[M+m, ml, J+ml^2]``. gravity: g [m/s^2].
      f_max: pump force F_max [N] of Eq. (30).
      k_x, x_max: position barrier gain [N] and limit [m] (Eq. 31).
      k_v, v_max: velocity barrier gain [N] and limit [m/s] (Eq. 32).
    """

    xi: jnp.ndarray
    gravity: jnp.ndarray
    f_max: jnp.ndarray
    k_x: jnp.ndarray
    x_max: jnp.ndarray
    k_v: jnp.ndarray
    v_max: jnp.ndarray


def pseudo_energy_xi(xi, gravity, theta, theta_dot):
    """E_p of Eq. (28) [J] from ``xi = [M+m, ml, J+ml^2]`` (Delta of Eq. 27)."""
    delta = xi[2] - (xi[1] * jnp.cos(theta)) ** 2 / xi[0]
    return 0.5 * delta * theta_dot**2 + xi[1] * gravity * (jnp.cos(theta) - 1.0)


def barrier(value, gain, limit):
    """Log barrier of Eqs. (31)-(32): ``gain sgn(v) log(1 - |v| / limit)``.

    0 at ``v = 0``, ``-> -sgn(v) inf`` as ``|v| -> limit`` (clipped at
    ``1 - BARRIER_EPS``, so finite beyond the limit). Same units as ``gain``.
    """
    ratio = jnp.minimum(jnp.abs(value) / limit, 1.0 - BARRIER_EPS)
    return gain * jnp.sign(value) * jnp.log1p(-ratio)


def _sgn_pos(v):
    return jnp.where(v >= 0, 1.0, -1.0)


def swing_up_force(data: SwingUpData, obs, *, barriers: bool = True,
                   barriers_always: bool = True):
    """The swing-up force of Eq. (33) [N] for one measured state ``obs`` ``(4,)``."""
    x, v, th, th_d = obs[0], obs[1], obs[2], obs[3]
    e_p = pseudo_energy_xi(data.xi, data.gravity, th, th_d)
    pump = -_sgn_pos(th_d * jnp.cos(th)) * data.f_max
    pump = jnp.where(e_p < 0, pump, 0.0)
    if not barriers:
        return pump
    bars = barrier(x, data.k_x, data.x_max) + barrier(v, data.k_v, data.v_max)
    if not barriers_always:
        bars = jnp.where(e_p < 0, bars, 0.0)
    return pump + bars


def valid_data(data: SwingUpData) -> jax.Array:
    """Traceable form of `make_swing_up`'s checks: xi a cart-pole (finite,
    ``M+m``, ``ml``, ``J+ml^2`` and ``Xi`` > 0), ``g``, ``f_max``, ``x_max``,
    ``v_max`` finite and > 0, ``k_x``, ``k_v`` finite and >= 0."""
    xi = data.xi
    ok = jnp.all(jnp.isfinite(xi)) & jnp.all(xi > 0) & (xi[2] * xi[0] - xi[1] ** 2 > 0)
    for v in (data.gravity, data.f_max, data.x_max, data.v_max):
        ok = ok & jnp.isfinite(v) & (v > 0)
    for v in (data.k_x, data.k_v):
        ok = ok & jnp.isfinite(v) & (v >= 0)
    return ok


def _no_state(data, key):
    del data, key
    return ()


@dataclasses.dataclass(frozen=True)
class _SwingUpAct:
    barriers: bool
    barriers_always: bool

    def __call__(self, data, ctrl_state, obs, key):
        del key
        force = swing_up_force(data, obs, barriers=self.barriers,
                               barriers_always=self.barriers_always)
        # data built under jit skip the checks: invalid ones command NaN (the
        # rollout flags it), never a plausible force
        return jnp.where(valid_data(data), force, jnp.nan), ctrl_state


def _positive(name, value, allow_zero=False):
    if not _concrete(value):
        return
    v = np.asarray(value, dtype=float)
    ok = np.isfinite(v) & ((v >= 0) if allow_zero else (v > 0))
    if not np.all(ok):
        rule = ">= 0" if allow_zero else "> 0"
        raise ValueError(
            f"{name} = {v.tolist()!r} is invalid: must be finite and {rule}"
        )


def make_swing_up(
    xi,
    *,
    f_max,
    gravity=9.81,
    k_x=DEFAULT_K_X,
    x_max=DEFAULT_X_MAX,
    k_v=DEFAULT_K_V,
    v_max=DEFAULT_V_MAX,
    barriers: bool = True,
    barriers_always: bool = True,
    force_limit=None,
    period: float | None = None,
) -> Controller:
    """Energy swing-up with log barriers, Eq. (33) (Eq. 30 with ``barriers=False``).

    Args:
      xi: ``(3,)`` identified ``[M+m, ml, J+ml^2]`` (for E_p only). gravity: g [m/s^2].
      f_max: pump force F_max [N], ``0 < f_max <= force_limit`` (when given).
      k_x [N], x_max [m], k_v [N], v_max [m/s]: barrier gains (>= 0) and limits (> 0).
      barriers, barriers_always: static (module docstring). period: [s] or None.
    Returns a stateless `Controller` (data `SwingUpData`); build it inside ``jax.vmap``
    for a batch. Concrete inputs are checked here (ValueError); traced data failing
    `valid_data` command NaN (failure ``nonfinite`` in `jaxpole.evaluate`)."""
    check_xi(xi)
    check_gravity(gravity)
    check_f_max(f_max, force_limit)
    _positive("x_max", x_max)
    _positive("v_max", v_max)
    _positive("k_x", k_x, allow_zero=True)
    _positive("k_v", k_v, allow_zero=True)
    data = SwingUpData(
        xi=jnp.asarray(xi, float), gravity=jnp.asarray(gravity, float),
        f_max=jnp.asarray(f_max, float), k_x=jnp.asarray(k_x, float),
        x_max=jnp.asarray(x_max, float), k_v=jnp.asarray(k_v, float),
        v_max=jnp.asarray(v_max, float),
    )
    return Controller(
        data=data, init_fn=_no_state,
        act_fn=_SwingUpAct(
            barriers=bool(barriers), barriers_always=bool(barriers_always)
        ),
        period=period, name="energy_swing_up" + ("_lbf" if barriers else ""),
    )


def check_f_max(f_max, force_limit=None):
    """ValueError unless ``0 < f_max`` (and ``<= force_limit`` when that is given)."""
    _positive("f_max", f_max)
    if force_limit is not None:
        _positive("force_limit", force_limit)
        if _concrete((f_max, force_limit)) and np.any(
            np.asarray(f_max, float) > np.asarray(force_limit, float)
        ):
            raise ValueError(
                f"f_max = {np.asarray(f_max).tolist()!r} N is above the force bound "
                f"force_limit = {np.asarray(force_limit).tolist()!r} N; the pump force "
                "must satisfy 0 < f_max <= force_limit"
            )
