"""Energy swing-up on the pseudo-energy (Sec. 3.1, Eqs. 27-33) with log barriers.

Pseudo-energy from identified ``xi = [M+m, ml, J+ml^2]`` and g (Eqs. 27-28):

    Delta = J+ml^2 - (ml cos th)^2 / (M+m),   E_p = Delta th_d^2 / 2 + ml g (cos th - 1)

``dE_p/dt = -ml F th_d cos(th) / (M+m)`` (Eq. 29, F the net force on the cart), so the
bang-bang law of Eq. (30), ``F = -sgn(th_d cos th) F_max`` while ``E_p < 0``, pumps
energy in. Eq. (33) adds the logarithmic barriers of Eqs. (31)-(32):

    F_x = k_x sgn(x) log(1 - |x| / x_max),   F_v = k_v sgn(v) log(1 - |v| / v_max)

which vanish at the centre, grow without bound (towards the centre) as ``|x| -> x_max``
or ``|v| -> v_max``, and oppose the motion in between.

Choices where the paper is silent (documented, measured in eval/):

* ``sgn(0)``: the pump direction uses ``sgn`` with ``sgn(0) = +1``, so that the law
  starts from the hanging pole at rest (``th_d = 0``; with Eq. (30)'s ``sgn(0) = 0``
  the rest state would be a fixed point).
* ``E_p >= 0``: the pump term is off (``0``, Eq. 30's second branch, taken for
  ``E_p >= 0`` rather than ``= 0`` exactly). The barrier terms stay on in both branches
  (``barriers_always=True``, default) so the cart is kept off the rail also once the
  pole has enough energy; ``barriers_always=False`` gives Eq. (33) literally.
* Beyond the limits (``|x| >= x_max``) the barrier's argument is clipped to
  ``1 - BARRIER_EPS`` (a large finite push towards the centre; the rollout bounds it).
* Defaults ``k_x = 0.25 N``, ``x_max = 0.2 m`` (= L, Remark 3), ``k_v = 3 N``,
  ``v_max = 1.0 m/s`` (with ``F_max = 2 N`` in `make_model_based`) were chosen by the
  grid searches of ``eval/sweep_defaults.py`` (model-based controller built from
  exact parameters, 256 Table-3 plants, seed 1, exact friction, no noise) over F_max
  in {1.5..4}, k_x in {0.25..8}, x_max in {0.15, 0.2}, k_v in {0..10}, v_max in
  {0.8..2.5}: 96.1 % success, within 0.4 % of the best point (96.5 %, k_x = 0.5,
  v_max = 0.8) but with robust neighbours (the best point borders a cliff where the
  velocity barrier stops the pump: k_v = 6, v_max = 0.8 gives 4 %). The velocity
  barrier matters most: without it (k_v = 0) at most 48 % succeed (rail hits).
"""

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
      xi: ``(3,)`` identified ``[M+m, ml, J+ml^2]`` (used for E_p only).
      f_max: pump force F_max [N], ``0 < f_max <= force_limit`` (when given).
      gravity: g [m/s^2]. k_x [N], x_max [m], k_v [N], v_max [m/s]: barrier gains
        (>= 0) and limits (> 0) of Eqs. (31)-(32).
      barriers, barriers_always: static; see the module docstring.
      force_limit: optional actuator bound [N] to check ``f_max`` against.
      period: sample period [s] or None (every simulation step).
    Returns:
      A stateless `Controller` (data `SwingUpData`). Jittable; batch by building it
      inside ``jax.vmap`` (every leaf then carries the batch axis). Concrete inputs
      are checked here; traced ones cannot be, so data failing `valid_data` make
      the controller command NaN (failure ``nonfinite`` in `jaxpole.evaluate`).
    """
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
