"""Closed-loop rollouts: a controller driving a plant for N steps with ``lax.scan``.

Written for one plant; batch with ``jax.vmap`` (or `simulate_batch`) over plants,
initial states, keys and, when the controller's data are batched, controllers.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxpole.controller import Controller
from jaxpole.controller import decimation as _decimation
from jaxpole.dynamics import DEFAULT_SMOOTHING, check_friction_mode, check_state
from jaxpole.integrate import advance, check_method, check_substeps
from jaxpole.params import CartPoleParams
from jaxpole.plant import SAMPLE_PERIOD, Realism, measure


@struct.dataclass
class Rollout:
    """A closed-loop trajectory (shapes for one plant; a batch adds leading axes).

    Attributes:
      states: ``(N+1, 4)`` true states, ``states[0]`` the initial one. After a
        non-finite step the last finite state is repeated (the element is frozen).
      observations: ``(N, 4)`` what the controller measured at each step (None when
        not recorded).
      commanded: ``(N,)`` force the controller asked for [N].
      forces: ``(N,)`` force applied to the plant [N]: bounded to
        ``[-force_limit, force_limit]`` and delayed as `Realism` says.
      rail_hit: ``(N+1,)`` bool, ``|x| > rail_half_length`` at that step.
      nonfinite: ``(N+1,)`` bool, True from the first step whose state or command was
        not finite (sticky).
    """

    states: jax.Array
    observations: jax.Array | None
    commanded: jax.Array
    forces: jax.Array
    rail_hit: jax.Array
    nonfinite: jax.Array

    @property
    def any_rail_hit(self) -> jax.Array:
        return jnp.any(self.rail_hit, axis=-1)

    @property
    def any_nonfinite(self) -> jax.Array:
        return jnp.any(self.nonfinite, axis=-1)


def simulate(
    params: CartPoleParams,
    controller: Controller,
    state0,
    key: jax.Array,
    *,
    n_steps: int,
    dt: float = SAMPLE_PERIOD,
    method: str = "rk4",
    substeps: int = 1,
    friction: str = "exact",
    smoothing: float = DEFAULT_SMOOTHING,
    realism: Realism | None = None,
    record_observations: bool = True,
) -> Rollout:
    """Run ``controller`` on one plant for ``n_steps`` steps of ``dt`` [s].

    At step i the sensors give ``obs = measure(realism, state_i)``, the controller
    commands ``u_i = act(ctrl_state, obs, key_i)`` (every ``period/dt`` steps; held in
    between), the plant receives ``clip(u, -force_limit, force_limit)`` (delayed by
    ``realism.delay_steps``) held over the step, and the integrator advances the state.

    Args:
      params: one plant (scalar leaves). state0: ``(4,)``. key: PRNG key (split for
        the controller's init, its per-step keys and the sensor noise).
      n_steps, method, substeps, friction: static. dt: step [s] (a Python float when the
        controller has a ``period``).
      realism: optional `Realism` (sensor noise, quantisation, actuator delay).
      record_observations: static; False leaves ``Rollout.observations`` None (saves
        memory and time in large batches).
    Returns:
      `Rollout`. Elements whose state goes non-finite are flagged and frozen, never
      propagated as NaN. Jittable and vmappable; differentiable with
      ``friction="smooth"`` or ``"none"``.
    """
    if not isinstance(n_steps, int) or n_steps < 1:
        raise ValueError(f"n_steps must be a static int >= 1, got {n_steps!r}")
    check_method(method)
    check_substeps(substeps)
    check_friction_mode(friction)
    if not isinstance(controller, Controller):
        raise TypeError(
            "controller must be a jaxpole Controller (init/act pair), "
            f"got {type(controller)}"
        )
    state0 = check_state(state0)
    if state0.ndim != 1:
        raise ValueError(
            f"simulate runs one plant: state0 must be (4,), got {state0.shape}; "
            "use simulate_batch or jax.vmap for a batch"
        )
    decimation = _decimation(controller.period, dt)
    delay = realism.delay_steps if realism is not None else 0
    k_init, k_run = jax.random.split(key)
    ctrl_state = controller.init(k_init)
    limit = params.force_limit
    half_rail = params.rail_half_length

    def body(carry, i):
        # the state is carried as four components (see jaxpole.integrate.advance)
        q, cstate, held, queue, dead = carry
        state = jnp.stack(q)
        # per-step keys derived in the loop, so XLA drops them when nothing uses them
        k_obs, k_act = jax.random.split(jax.random.fold_in(k_run, i))
        obs = measure(realism, state, k_obs)
        if decimation == 1:
            cmd, cstate = controller.act(cstate, obs, k_act)
        else:
            cmd, cstate = jax.lax.cond(
                i % decimation == 0,
                lambda cs: controller.act(cs, obs, k_act),
                lambda cs: (held, cs),
                cstate,
            )
        cmd = jnp.asarray(cmd, dtype=dtype).reshape(())
        bounded = jnp.clip(cmd, -limit, limit)
        if delay:
            applied, queue = queue[0], jnp.concatenate([queue[1:], bounded[None]])
        else:
            applied = bounded
        new = advance(
            params,
            q,
            applied,
            dt,
            method=method,
            substeps=substeps,
            friction=friction,
            smoothing=smoothing,
        )
        finite = jnp.isfinite(new[0]) & jnp.isfinite(new[1])
        finite = finite & jnp.isfinite(new[2]) & jnp.isfinite(new[3])
        dead = dead | ~finite | ~jnp.isfinite(cmd)
        new = tuple(jnp.where(dead, a, b) for a, b in zip(q, new, strict=True))
        out = (
            # rows of four: moving the batch axis in front is then a copy of rows;
            # four (N,) component trajectories would be a strided gather, 2x slower
            jnp.stack(new),
            obs if record_observations else None,
            cmd,
            jnp.where(dead, 0.0, applied),
            dead,
        )
        return (new, cstate, cmd, queue, dead), out

    dtype = state0.dtype
    queue = jnp.zeros((delay,), dtype)
    dead0 = ~jnp.all(jnp.isfinite(state0))
    q0 = tuple(state0[i] for i in range(4))
    carry0 = (q0, ctrl_state, jnp.zeros((), dtype), queue, dead0)
    _, (states, obs, cmds, forces, dead) = jax.lax.scan(
        body, carry0, jnp.arange(n_steps)
    )
    states = jnp.concatenate([state0[None], states])
    nonfinite = jnp.concatenate([dead0[None], dead])
    rail_hit = jnp.abs(states[:, 0]) > half_rail
    return Rollout(
        states=states,
        observations=obs,
        commanded=cmds,
        forces=forces,
        rail_hit=rail_hit,
        nonfinite=nonfinite,
    )


def simulate_batch(
    params: CartPoleParams,
    controller: Controller,
    states0,
    keys: jax.Array,
    *,
    batched_controller: bool = False,
    **kwargs,
) -> Rollout:
    """`simulate` vmapped over plants, initial states and keys (leading axis B).

    ``params`` leaves, ``states0`` ``(B, 4)`` and ``keys`` ``(B, ...)`` share the batch
    axis; set ``batched_controller`` when the controller's data do too. Keyword
    arguments are those of `simulate`. Wrap in ``jax.jit`` (or use
    ``jaxpole.parallel.shard_batch`` first to spread B over all CPU devices).
    """

    def one(p, c, s, k):
        return simulate(p, c, s, k, **kwargs)

    c_axis = 0 if batched_controller else None
    return jax.vmap(one, in_axes=(0, c_axis, 0, 0))(params, controller, states0, keys)
