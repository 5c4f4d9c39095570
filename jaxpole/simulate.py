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
from jaxpole.dynamics import DEFAULT_SMOOTHING, check_friction_mode
from jaxpole.integrate import (
    advance,
    as_state,
    check_dt,
    check_method,
    check_substeps,
    dt_ok,
)
from jaxpole.params import CartPoleParams, check_plant, is_concrete, is_valid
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
      invalid: ``()`` bool, True when the plant or ``dt`` was outside its valid set
        (`jaxpole.params.is_valid`, ``dt`` finite and > 0), which only a traced
        plant or step can be (concrete ones are refused). Such a rollout has no
        trajectory: its states, observations and forces are NaN and ``nonfinite``
        is True throughout. (None in a `Rollout` built by hand.)
    """

    states: jax.Array
    observations: jax.Array | None
    commanded: jax.Array
    forces: jax.Array
    rail_hit: jax.Array
    nonfinite: jax.Array
    invalid: jax.Array | None = None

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

    Invalid input is refused before tracing: TypeError/ValueError naming the
    argument (a batch of plants, a state that is not ``(4,)``, a key that is not a
    PRNG key, a concrete plant outside the physical set, a concrete ``dt`` that is
    not finite and > 0). Under jit the plant's and ``dt``'s validity is flagged
    instead: ``Rollout.invalid`` True, NaN states, ``nonfinite`` True.
    """
    return _simulate(params, controller, state0, key, n_steps=n_steps, dt=dt,
                     method=method, substeps=substeps, friction=friction,
                     smoothing=smoothing, realism=realism,
                     record_observations=record_observations, where="simulate")


def check_key(key, where: str, batch: tuple = ()) -> None:
    """TypeError unless ``key`` is a PRNG key array of batch shape ``batch``: a typed
    key (``jax.random.key``) of shape ``batch`` or a raw uint32 key
    (``jax.random.PRNGKey``) of shape ``batch + (2,)`` (the default implementation's
    key shape)."""
    dtype = getattr(key, "dtype", None)
    shape = tuple(jnp.shape(key)) if dtype is not None else None
    typed = dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key)
    if typed and shape == tuple(batch):
        return
    raw = tuple(jax.random.key_data(jax.random.key(0)).shape)  # (2,) for threefry
    if dtype == jnp.uint32 and shape == tuple(batch) + raw:
        return
    want = "one PRNG key" if not batch else f"{batch[0]} PRNG keys (leading axis)"
    got = (f"{type(key).__name__} {key!r}" if dtype is None
           else f"an array of dtype {dtype} and shape {shape}")
    raise (ValueError if typed or dtype == jnp.uint32 else TypeError)(
        f"{where}: key must be {want}: jax.random.key(seed) or "
        f"jax.random.PRNGKey(seed){' split into the batch' if batch else ''}; got "
        f"{got}"
    )


def _check_command(cmd, controller: Controller, where: str):
    """The controller's force as a scalar, or ValueError (e.g. one controller per
    plant given without ``batched_controller=True``)."""
    cmd = jnp.asarray(cmd)
    if cmd.size != 1:
        raise ValueError(
            f"{where}: controller {controller.name!r} returned a force of shape "
            f"{cmd.shape}, expected a scalar [N]; a controller whose data carry a "
            "batch axis (one per plant) needs simulate_batch/evaluate with "
            "batched_controller=True"
        )
    if not (jnp.issubdtype(cmd.dtype, jnp.floating)
            or jnp.issubdtype(cmd.dtype, jnp.integer)):
        raise TypeError(f"{where}: controller {controller.name!r} returned a force of "
                        f"dtype {cmd.dtype}; expected a real number [N]")
    return cmd


def _simulate(params, controller, state0, key, *, n_steps, dt, method, substeps,
              friction, smoothing, realism, record_observations, where,
              checked=False):
    """`simulate`; ``checked``: the plant and ``dt`` were validated concretely by the
    caller (`simulate_batch`), so no validity flag is traced."""
    if isinstance(n_steps, bool) or not isinstance(n_steps, int) or n_steps < 1:
        raise ValueError(f"{where}: n_steps must be a static int >= 1, got "
                         f"{n_steps!r}")
    check_method(method)
    check_substeps(substeps)
    check_friction_mode(friction)
    if not isinstance(controller, Controller):
        raise TypeError(
            f"{where}: controller must be a jaxpole Controller (init/act pair), "
            f"got {type(controller)}"
        )
    if realism is not None and not isinstance(realism, Realism):
        raise TypeError(f"{where}: realism must be a jaxpole.plant.Realism or None, "
                        f"got {type(realism).__name__}")
    check_plant(params, where, batch="one")
    check_dt(dt, where)
    state0 = as_state(state0, where, "state0")
    if state0.ndim != 1:
        raise ValueError(
            f"{where} runs one plant: state0 must be (4,), got {state0.shape}; "
            "use simulate_batch or jax.vmap for a batch"
        )
    check_key(key, where)
    decimation = _decimation(controller.period, dt)
    checked = checked or (is_concrete(params) and not isinstance(dt, jax.core.Tracer))
    valid = None if checked else is_valid(params) & dt_ok(dt)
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
        cmd = _check_command(cmd, controller, where).astype(dtype).reshape(())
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
    if valid is not None:
        dead0 = dead0 | ~valid
    q0 = tuple(state0[i] for i in range(4))
    carry0 = (q0, ctrl_state, jnp.zeros((), dtype), queue, dead0)
    _, (states, obs, cmds, forces, dead) = jax.lax.scan(
        body, carry0, jnp.arange(n_steps)
    )
    states = jnp.concatenate([state0[None], states])
    nonfinite = jnp.concatenate([dead0[None], dead])
    if valid is not None:  # an unphysical plant or step: no trajectory at all
        states, obs, cmds, forces = (
            None if a is None else jnp.where(valid, a, jnp.nan)
            for a in (states, obs, cmds, forces))
    rail_hit = jnp.abs(states[:, 0]) > half_rail
    return Rollout(
        states=states,
        observations=obs,
        commanded=cmds,
        forces=forces,
        rail_hit=rail_hit,
        nonfinite=nonfinite,
        invalid=jnp.zeros((), bool) if valid is None else ~valid,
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

    where = "simulate_batch"
    if not isinstance(controller, Controller):
        raise TypeError(f"{where}: controller must be a jaxpole Controller "
                        f"(init/act pair), got {type(controller)}")
    (batch,) = check_plant(params, where, batch="leading")
    states0 = as_state(states0, where, "states0")
    if states0.shape != (batch, 4):
        raise ValueError(
            f"{where}: params has a leading batch axis of {batch} but states0 has "
            f"shape {states0.shape}; expected ({batch}, 4), one initial state per "
            "plant"
        )
    check_key(keys, where, (batch,))
    check_dt(kwargs.get("dt", 0.01), where)
    check_controller_batch(controller, batch, batched_controller, where)
    checked = is_concrete(params) and not isinstance(kwargs.get("dt"), jax.core.Tracer)

    def one(p, c, s, k):
        return _simulate(p, c, s, k, **{**_DEFAULTS, **kwargs}, where=where,
                         checked=checked)

    c_axis = 0 if batched_controller else None
    try:
        return jax.vmap(one, in_axes=(0, c_axis, 0, 0))(params, controller, states0,
                                                         keys)
    except (TypeError, ValueError) as err:
        if batched_controller or not _leads_with(controller, batch):
            raise
        raise ValueError(
            f"{where}: the controller failed on one plant ({_first_line(err)}); every "
            f"leaf of its data has leading axis {batch}, the batch size: for one "
            "controller per plant pass batched_controller=True"
        ) from err


_DEFAULTS = dict(n_steps=None, dt=SAMPLE_PERIOD, method="rk4", substeps=1,
                 friction="exact",
                 smoothing=DEFAULT_SMOOTHING, realism=None, record_observations=True)


def _first_line(err: Exception) -> str:
    lines = str(err).strip().splitlines()
    return lines[0] if lines else type(err).__name__


def _leads_with(controller: Controller, batch: int) -> bool:
    leaves = jax.tree_util.tree_leaves(controller.data)
    return bool(leaves) and all(
        jnp.ndim(x) >= 1 and jnp.shape(x)[0] == batch for x in leaves)


def check_controller_batch(controller: Controller, batch: int,
                           batched_controller: bool, where: str) -> None:
    """ValueError when ``batched_controller=True`` but some leaf of the controller's
    data lacks the leading batch axis ``batch``."""
    if not batched_controller:
        return
    leaves = jax.tree_util.tree_leaves(controller.data)
    bad = [tuple(jnp.shape(x)) for x in leaves
           if jnp.ndim(x) < 1 or jnp.shape(x)[0] != batch]
    if bad or not leaves:
        raise ValueError(
            f"{where}: batched_controller=True needs every leaf of controller.data "
            f"to have leading axis {batch} (one controller per plant); got "
            f"{'no leaves' if not leaves else 'leaves of shape ' + str(bad[:3])}"
        )
