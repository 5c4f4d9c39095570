"""Friction feed-forward compensation (Sec. 2.2, Fig. 2) from identified Fc and k.

Around any controller with command ``u`` and measured cart velocity ``v``, the
command is ``u + F_ff`` (Eq. 5's model), added before the rollout's force bound:

* moving (``|v| > v_rest``): ``F_ff = F_c sgn(v) + k v``, so the net force is ``u``;
* at rest (``|v| <= v_rest``): ``F_ff = F_c sat(u / u_rest) + k v``: the cart breaks
  away in the direction of the command (Eq. 5's ``sgn(0) = 0`` would leave it stuck
  for ``|u| <= F_c``). ``u_rest = 0`` (default) is a pure sign; ``u_rest > 0`` [N]
  ramps the term in, against chattering with noisy sensors."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxpole.controller import Controller
from jaxpole.controllers.lqr import _concrete

DEFAULT_V_REST = 0.0  # [m/s]


@struct.dataclass
class FrictionCompensationData:
    """Data: the wrapped controller and the identified friction model (traced leaves).

    Attributes:
      inner: the wrapped `Controller`.
      coulomb: F_c [N]. viscous: k [N s/m].
      v_rest: [m/s] speeds at or below this count as "at rest".
      u_rest: [N] ramp width of the breakaway term (0: sign of the command).
    """

    inner: Controller
    coulomb: jnp.ndarray
    viscous: jnp.ndarray
    v_rest: jnp.ndarray
    u_rest: jnp.ndarray


def friction_feedforward(u, v, coulomb, viscous, v_rest=DEFAULT_V_REST, u_rest=0.0):
    """``F_ff`` [N] for command ``u`` [N], measured velocity ``v`` [m/s] (see doc)."""
    safe = jnp.where(u_rest > 0, u_rest, 1.0)
    breakaway = jnp.where(u_rest > 0, jnp.clip(u / safe, -1.0, 1.0), jnp.sign(u))
    direction = jnp.where(jnp.abs(v) > v_rest, jnp.sign(v), breakaway)
    return coulomb * direction + viscous * v


def _init(data, key):
    return data.inner.init(key)


def _act(data, ctrl_state, obs, key):
    u, ctrl_state = data.inner.act(ctrl_state, obs, key)
    u = jnp.asarray(u)
    ff = friction_feedforward(u, obs[1], data.coulomb, data.viscous, data.v_rest,
                              data.u_rest)
    # traced values skip `make_friction_compensation`'s checks: a negative or
    # non-finite friction model commands NaN, never a plausible force
    ok = jnp.asarray(True)
    for v in (data.coulomb, data.viscous, data.v_rest, data.u_rest):
        ok = ok & jnp.isfinite(v) & (v >= 0)
    return jnp.where(ok, u + ff, jnp.nan), ctrl_state


def _nonneg(name, value):
    if _concrete(value):
        v = np.asarray(value, dtype=float)
        if not np.all(np.isfinite(v)) or np.any(v < 0):
            raise ValueError(f"{name} = {v.tolist()!r} is invalid: must be finite and "
                             ">= 0")


def make_friction_compensation(
    controller: Controller,
    coulomb,
    viscous,
    *,
    v_rest=DEFAULT_V_REST,
    u_rest=0.0,
) -> Controller:
    """Wrap ``controller`` with the friction feed-forward of Fig. 2.

    Args:
      controller: the `Controller` whose command is compensated (its state passes
        through unchanged; period and sample timing are kept).
      coulomb: identified F_c [N] (>= 0). viscous: identified k [N s/m] (>= 0).
      v_rest: [m/s] rest threshold (>= 0). u_rest: [N] breakaway ramp (>= 0).
    Returns:
      A `Controller` commanding ``u + F_ff``. Jittable; batch by building inside
      ``jax.vmap`` or passing batched leaves.
    """
    if not isinstance(controller, Controller):
        raise TypeError(
            f"controller must be a jaxpole Controller, got {type(controller)}"
        )
    for name, value in (("coulomb", coulomb), ("viscous", viscous),
                        ("v_rest", v_rest), ("u_rest", u_rest)):
        _nonneg(name, value)
    data = FrictionCompensationData(
        inner=controller, coulomb=jnp.asarray(coulomb, float),
        viscous=jnp.asarray(viscous, float), v_rest=jnp.asarray(v_rest, float),
        u_rest=jnp.asarray(u_rest, float),
    )
    return Controller(data=data, init_fn=_init, act_fn=_act, period=controller.period,
                      name=controller.name + "+friction_ff")
