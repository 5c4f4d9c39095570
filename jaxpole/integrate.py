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
import numpy as np

from jaxpole.dynamics import (
    DEFAULT_SMOOTHING,
    accelerations,
    check_friction_mode,
    coulomb_direction,
)
from jaxpole.params import CartPoleParams, check_plant, is_concrete, is_valid

METHODS = ("euler", "semi_implicit", "rk4")


def check_method(method: str) -> str:
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    return method


def check_substeps(substeps) -> int:
    if not isinstance(substeps, int) or isinstance(substeps, bool) or substeps < 1:
        raise ValueError(f"substeps must be a static int >= 1, got {substeps!r}")
    return substeps


def check_dt(dt, where: str) -> None:
    """ValueError unless a concrete ``dt`` [s] is finite and > 0 (every element of an
    array); TypeError unless it is a real number. A traced ``dt`` passes: `dt_ok`
    flags it inside jit."""
    if isinstance(dt, jax.core.Tracer):
        return
    if isinstance(dt, bool) or not isinstance(dt, int | float | np.number | np.ndarray
                                              | jax.Array):
        raise TypeError(f"{where}: dt = {dt!r} must be a real number of seconds, got "
                        f"{type(dt).__name__}")
    value = np.asarray(dt)
    if not (np.issubdtype(value.dtype, np.floating)
            or np.issubdtype(value.dtype, np.integer)):
        raise TypeError(f"{where}: dt must be a real number of seconds, got dtype "
                        f"{value.dtype}")
    value = value.astype(float)
    if not np.all(np.isfinite(value) & (value > 0)):
        bad = value.reshape(-1)[np.argmin(np.isfinite(value) & (value > 0))]
        raise ValueError(f"{where}: dt = {float(bad)!r} s is invalid: dt must be a "
                         "finite step > 0 s")


def dt_ok(dt) -> jax.Array:
    """Traceable: True where ``dt`` is finite and > 0 (the rule of `check_dt`)."""
    dt = jnp.asarray(dt)
    return jnp.isfinite(dt) & (dt > 0)


def as_state(state, where: str, name: str = "state") -> jax.Array:
    """``state`` as a float array of shape ``(..., 4)``.

    Lists and integer arrays become the default float dtype, as do float16 and
    bfloat16 (too coarse for the step's arithmetic: the answer would be wrong, not
    merely rounded); float32 and float64 are kept. TypeError for bool, complex and
    non-numeric values; ValueError for a last axis other than 4.
    """
    try:
        arr = jnp.asarray(state)
    except (TypeError, ValueError) as err:
        raise TypeError(
            f"{where}: {name} = {_short(state)} is not a numeric array; pass "
            "[x, x_dot, theta, theta_dot] as floats"
        ) from err
    if arr.dtype == jnp.bool_ or jnp.issubdtype(arr.dtype, jnp.complexfloating):
        raise TypeError(
            f"{where}: {name} has dtype {arr.dtype}; allowed: real numbers "
            "(float32/float64; ints and lists are converted)"
        )
    if arr.dtype not in (jnp.float32, jnp.float64):
        arr = arr.astype(jnp.result_type(float))
    if arr.shape[-1:] != (4,):
        raise ValueError(
            f"{where}: {name} must have shape (..., 4) = [x, x_dot, theta, theta_dot], "
            f"got shape {arr.shape}"
        )
    return arr


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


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
        traced (sweepable). Broadcasting batches (e.g. params ``(B,)`` with state
        ``(B, 4)``) work too; shapes that do not broadcast are refused.
      method, substeps, friction: static (see module and `jaxpole.dynamics`).
    Returns:
      The state after ``dt``, shape ``(4,)``. Jittable, vmappable, differentiable.

    Invalid input: concrete ``params`` outside the physical set
    (`jaxpole.params.CartPoleParams.validate`) or a concrete ``dt`` that is not finite
    and > 0 raise ValueError before tracing; under jit the same rules
    (`jaxpole.params.is_valid`, `dt_ok`) give an all-NaN state.
    """
    check_method(method)
    check_substeps(substeps)
    check_friction_mode(friction)
    check_plant(params, "step")
    check_dt(dt, "step")
    state = as_state(state, "step")
    try:
        force = jnp.asarray(force)
    except (TypeError, ValueError) as err:
        raise TypeError(f"step: force = {_short(force)} is not a number [N]") from err
    if force.dtype == jnp.bool_ or not (jnp.issubdtype(force.dtype, jnp.floating)
                                        or jnp.issubdtype(force.dtype, jnp.integer)):
        raise TypeError(f"step: force has dtype {force.dtype}; allowed: a real number "
                        "[N]")
    shapes = {"params": tuple(params.batch_shape), "state": state.shape[:-1],
              "force": force.shape, "dt": tuple(jnp.shape(dt))}
    try:
        jnp.broadcast_shapes(*shapes.values())
    except ValueError:
        given = ", ".join(f"{k} {v}" for k, v in shapes.items())
        raise ValueError(
            f"step: batch shapes do not broadcast ({given}): step takes one plant, "
            "state (4,) and a scalar force; batch them alike or use jax.vmap"
        ) from None
    new = step_valid(params, state, force, dt, method=method, substeps=substeps,
                     friction=friction, smoothing=smoothing)
    if is_concrete(params) and not isinstance(dt, jax.core.Tracer):
        return new  # checked above: valid
    ok = is_valid(params) & dt_ok(dt)
    return jnp.where(ok[..., None], new, jnp.nan)


def step_valid(params, state, force, dt, *, method: str = "rk4", substeps: int = 1,
               friction: str = "exact", smoothing: float = DEFAULT_SMOOTHING):
    """`step` without its checks and without the validity flag, for callers whose
    plants and step are valid by construction (the environment core draws its
    plants from validated ranges): the same arithmetic, and the same compiled
    program as before the flag existed. ``state`` ``(..., 4)``."""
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
