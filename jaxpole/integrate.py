"""Time integration of the cart-pole with a zero-order-hold force.

Three explicit schemes (static choice ``method``): ``"euler"`` (order 1),
``"semi_implicit"`` (symplectic Euler: velocities first, then positions with the new
velocities; order 1, bounded energy error) and ``"rk4"`` (classical Runge-Kutta,
order 4, default). The force is held constant over the step ``dt`` [s], which is split
into ``substeps`` equal sub-steps (static).

With ``friction="exact"`` the Coulomb direction is frozen over each sub-step
(`jaxpole.dynamics.coulomb_direction`: the sign of the velocity, or at rest 0 while the
cart sticks and the break-away direction otherwise), so every stage integrates one
smooth ODE; if the velocity then changed sign within the sub-step, the cart ends it at
rest where it stopped (linear interpolation of the velocity), so friction alone never
reverses a moving cart. The next sub-step's stick test decides whether it breaks away.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxpole.dynamics import (
    DEFAULT_SMOOTHING,
    accelerations,
    check_friction_mode,
    check_state,
    coulomb_direction,
)
from jaxpole.params import CartPoleParams

METHODS = ("euler", "semi_implicit", "rk4")


def check_method(method: str) -> str:
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    return method


def check_substeps(substeps) -> int:
    if not isinstance(substeps, int) or isinstance(substeps, bool) or substeps < 1:
        raise ValueError(f"substeps must be a static int >= 1, got {substeps!r}")
    return substeps


def _one_substep(params, q, force, h, method, friction, smoothing):
    # The state is a tuple of four scalars (stacked only by `step`): under vmap a
    # stack becomes a concatenate that XLA's CPU fusion evaluates per output column,
    # recomputing the whole step for each of them.
    direction = coulomb_direction(params, q, force) if friction == "exact" else None

    def f(s):
        x_dd, th_dd = accelerations(
            params,
            s,
            force,
            friction=friction,
            smoothing=smoothing,
            direction=direction,
        )
        return (s[1], x_dd, s[3], th_dd)

    def axpy(a, k, s):
        return tuple(si + a * ki for si, ki in zip(s, k, strict=True))

    if method == "euler":
        new = axpy(h, f(q), q)
    elif method == "semi_implicit":
        d = f(q)
        v_x, v_t = q[1] + h * d[1], q[3] + h * d[3]
        new = (q[0] + h * v_x, v_x, q[2] + h * v_t, v_t)
    else:
        k1 = f(q)
        k2 = f(axpy(0.5 * h, k1, q))
        k3 = f(axpy(0.5 * h, k2, q))
        k4 = f(axpy(h, k3, q))
        new = tuple(
            si + (h / 6.0) * (a + 2.0 * b + 2.0 * c + d)
            for si, a, b, c, d in zip(q, k1, k2, k3, k4, strict=True)
        )
    if friction == "exact":
        new = _stop_on_reversal(q, new, h, direction)
    return new


def _stop_on_reversal(old, new, h, direction):
    """End a sub-step at rest if the cart's velocity changed sign within it.

    The stop time is found by linear interpolation of the velocity,
    ``tau = h v0 / (v0 - v1)``, and the cart ends where it stopped,
    ``x0 + v0 tau / 2``, so its position is monotone as well.
    """
    v0, v1 = old[1], new[1]
    reversed_ = direction * v1 < 0.0
    tau = h * v0 / jnp.where(reversed_, v0 - v1, 1.0)
    x_stop = old[0] + 0.5 * v0 * tau
    return (
        jnp.where(reversed_, x_stop, new[0]),
        jnp.where(reversed_, 0.0, v1),
        new[2],
        new[3],
    )


def step(
    params: CartPoleParams,
    state,
    force,
    dt,
    *,
    method: str = "rk4",
    substeps: int = 1,
    friction: str = "exact",
    smoothing: float = DEFAULT_SMOOTHING,
) -> jax.Array:
    """Advance one plant by ``dt`` [s] under a constant (zero-order-hold) force [N].

    Args:
      params: one plant; state: ``(4,)``; force: scalar [N], applied as given (clip it
        to ``params.force_limit`` before, as `jaxpole.simulate` does); dt: step [s],
        traced (sweepable).
      method, substeps, friction: static (see module and `jaxpole.dynamics`).
    Returns:
      The state after ``dt``, shape ``(4,)``. Jittable, vmappable, differentiable.
    """
    check_method(method)
    check_substeps(substeps)
    check_friction_mode(friction)
    state = check_state(state)
    q = tuple(state[..., i] for i in range(4))
    return jnp.stack(
        advance(params, q, force, dt, method=method, substeps=substeps,
                friction=friction, smoothing=smoothing),
        axis=-1,
    )


def advance(params, q, force, dt, *, method, substeps, friction, smoothing):
    """`step` on a state given as a tuple ``(x, x_dot, theta, theta_dot)`` of arrays
    of one float dtype; returns the new tuple. For loops that keep the state as
    separate components (`jaxpole.simulate`): no stack per step."""
    h = jnp.asarray(dt, dtype=q[0].dtype) / substeps
    if substeps == 1:
        return _one_substep(params, q, force, h, method, friction, smoothing)

    def body(_, s):
        return _one_substep(params, s, force, h, method, friction, smoothing)

    return jax.lax.fori_loop(0, substeps, body, tuple(q))
