"""The RL environment core: the cart-pole tasks of Sec. 4.2 as a gymnax-style system.

    core = CartPole(task="swingup")              # or "balance"; static settings
    params = core.default_params                 # EnvParams, traced leaves
    obs, state = core.reset(key, params)         # ONE environment; vmap for a batch
    obs, state, reward, terminated, truncated, info = core.step(key, state, a, params)

Each reset draws a Table 3 plant and a Sec. 5.3.1 start from ``params``; `step` resets
on termination (no bootstrapping) or truncation (bootstrap from ``info["final_obs"]``),
``step_env`` / ``reset_env`` do not. Variants (sensor noise, the filter, an observation
history, the hand-over) are wrappers with their own state (`jaxpole.env.wrappers`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxpole.controller import SWITCH_ANGLE
from jaxpole.dynamics import wrap_angle
from jaxpole.integrate import check_substeps, step_valid
from jaxpole.params import (
    FIELD_NAMES,
    CartPoleParams,
    ParamRanges,
    table3_ranges,
    uniform_pole_inertia,
)

TASKS = ("swingup", "balance")
OBS_SIZE = 5
# Eq. (40)/(41): (angle weight, terminal penalty)
REWARD_WEIGHTS = {"swingup": (10.0, 1000.0), "balance": (5.0, 200.0)}
SUCCESS_ANGLE = 0.1  # [rad] swing-up success: |theta| below this at the time limit
# Sec. 5.3.1 initial-state ranges per task: x0 [m], v0 [m/s], theta0 [rad],
# theta_dot0 [rad/s]
INITIAL_RANGES = {
    "swingup": dict(x0=(-0.03, 0.03), v0=(-0.2, 0.2), theta0=(np.pi, np.pi),
                    theta_dot0=(0.0, 0.0)),
    "balance": dict(x0=(-0.03, 0.03), v0=(-0.2, 0.2),
                    theta0=(-SWITCH_ANGLE, SWITCH_ANGLE), theta_dot0=(-4.0, 4.0)),
}
_STATE_RANGES = ("x0", "v0", "theta0", "theta_dot0")


@struct.dataclass
class EnvParams:
    """Traced settings of the cart-pole tasks (a pytree; one jit serves all values).

    Attributes:
      ranges: `ParamRanges` sampled at every reset (Table 3 by default).
      base: the plant supplying the fields not randomised (rail L, force bound, g).
      x0, v0, theta0, theta_dot0: ``(2,)`` ``(lo, hi)`` uniform initial-state ranges
        [m, m/s, rad, rad/s]; theta from upright (pi = hanging).
      theta_limit: balance termination angle [rad] (0.35).
      randomise: bool; False uses ``base`` at every reset (the ranges are ignored).
      max_steps_in_episode: static int, the time limit in control steps (500 = 10 s).
    """

    ranges: ParamRanges
    base: CartPoleParams
    x0: jax.Array
    v0: jax.Array
    theta0: jax.Array
    theta_dot0: jax.Array
    theta_limit: jax.Array
    randomise: jax.Array
    max_steps_in_episode: int = struct.field(pytree_node=False, default=500)


@struct.dataclass
class EnvState:
    """One environment of the core: true state, its episode's plant, step count and
    return so far."""

    state: jax.Array  # (4,) [x, x_dot, theta, theta_dot]
    plant: CartPoleParams
    time: jax.Array  # int32 control steps taken in the episode
    episode_return: jax.Array  # return so far [reward units]


def features(state: jax.Array) -> jax.Array:
    """``[x, x_dot, theta, theta_dot]`` ``(..., 4)`` -> ``[x, x_dot, sin th, cos th,
    th_dot]`` ``(..., 5)``."""
    return jnp.stack(
        [state[..., 0], state[..., 1], jnp.sin(state[..., 2]),
         jnp.cos(state[..., 2]), state[..., 3]],
        axis=-1,
    )


# The cart-pole's mirror symmetry (x, theta, F) -> (-x, -theta, -F): the signs it
# puts on the features [x, x_dot, sin th, cos th, th_dot] of one frame.
MIRROR_SIGNS = (-1.0, -1.0, -1.0, 1.0, -1.0)


def mirror_features(obs: jax.Array) -> jax.Array:
    """The mirror image of observations ``obs`` ``(..., 5 k)`` (k frames of
    `features`): every frame's features times `MIRROR_SIGNS`. Eq. (1)-(2), the
    friction, the rail, the start ranges and Eq. (40)/(41) are all symmetric under
    ``(x, theta, F) -> (-x, -theta, -F)``, so the mirrored transition (``-F``, the
    same reward) is one the plant could have produced."""
    frames, rest = divmod(obs.shape[-1], OBS_SIZE)
    if rest:
        raise ValueError(f"mirror_features: the last axis ({obs.shape[-1]}) is not a "
                         f"whole number of {OBS_SIZE}-feature frames")
    return obs * jnp.asarray(MIRROR_SIGNS * frames, obs.dtype)


def plant_features(plant: CartPoleParams, ranges: ParamRanges) -> jax.Array:
    """The randomised parameters of ``plant`` mapped linearly onto [-1, 1] over
    ``ranges``: ``2 (v - lo) / (hi - lo) - 1`` per field of ``ranges.bounds`` (sorted
    order); shape ``batch + (F,)``, the plant's dtype. A field with ``lo == hi``
    gives 0. Privileged information for an asymmetric critic."""
    cols = []
    for name, (lo, hi) in ranges.bounds.items():
        v = jnp.asarray(getattr(plant, name))
        lo, hi = jnp.asarray(lo, v.dtype), jnp.asarray(hi, v.dtype)
        width = hi - lo
        safe = jnp.where(width > 0, width, 1.0)
        cols.append(jnp.where(width > 0, 2.0 * (v - lo) / safe - 1.0, 0.0))
    return jnp.stack(cols, axis=-1)


def check_action(action) -> jax.Array:
    """The force of one environment as a scalar: shape ``()`` or ``(1,)``, a real
    number type. Raises ``ValueError`` / ``TypeError`` (before tracing) otherwise."""
    shape = np.shape(action)
    if shape not in ((), (1,)):
        raise ValueError(
            f"action must be one force [N] of shape () or (1,) per environment "
            f"(vmap for a batch), got shape {shape}"
        )
    dtype = jnp.result_type(action) if hasattr(action, "dtype") else None
    if dtype is None:
        try:
            dtype = np.asarray(action).dtype
        except Exception as err:  # noqa: BLE001 - any non-array input
            raise TypeError(f"action must be a real number, got {action!r}") from err
    if not (jnp.issubdtype(dtype, jnp.floating) or jnp.issubdtype(dtype, jnp.integer)):
        raise TypeError(
            f"action must have a real (float or int) dtype, got {dtype}"
        )
    return jnp.reshape(jnp.asarray(action), ())


_GOLDEN = 0x9E3779B9  # Weyl increment of the counter (2^32 / golden ratio)


def _fmix32(h):
    """MurmurHash3's 32-bit finaliser: a bijective avalanche mix of a uint32."""
    h = h ^ (h >> 16)
    h = h * jnp.uint32(0x85EBCA6B)
    h = h ^ (h >> 13)
    h = h * jnp.uint32(0xC2B2AE35)
    return h ^ (h >> 16)


def uniform16(key: jax.Array, n: int, dtype=float) -> tuple[jax.Array, ...]:
    """``n`` uniform scalars on ``[0, 1)`` (``dtype``), 16 bits each, from ``key``.

    The reset's randomness, drawn at every step of a batch (auto-reset under vmap
    computes the reset whether or not the episode ended), so it is cheap: the key's 64
    bits (`jax.random.key_data`) are expanded in counter mode by MurmurHash3's
    finaliser, ``w_i = fmix(k0 ^ fmix(k1 + (i + 1) G))``, each 32-bit word giving two
    16-bit uniforms; elementwise integer work that XLA fuses with the step (threefry
    runs as its own kernels; `benchmarks/bench_env.py`). Same key, same numbers; split
    keys give independent-looking draws (`tests/test_env.py` checks moments and
    correlations)."""
    if jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key):
        data = jax.random.key_data(key).reshape(-1)
    else:  # a raw uint32 key (jax.random.PRNGKey)
        data = jnp.asarray(key).reshape(-1)
    k0, k1 = data[0].astype(jnp.uint32), data[1].astype(jnp.uint32)
    scale = jnp.asarray(2.0**-16, dtype)
    out = []
    for i in range(-(-n // 2)):
        w = _fmix32(k0 ^ _fmix32(k1 + jnp.uint32(((i + 1) * _GOLDEN) % 2**32)))
        out += [(w >> 16).astype(dtype) * scale, (w & 0xFFFF).astype(dtype) * scale]
    return tuple(out[:n])


class Environment:
    """Base of the core and its wrappers: `step` resets automatically on
    ``terminated | truncated`` from the non-resetting `step_env` / `reset_env` that a
    subclass defines.

    ``step_env(key, state, action, params) -> (obs, state, reward, terminated,
    truncated, info)`` and ``reset_env(key, params) -> (obs, state)``.
    """

    observation_size: int
    # whether `step_env` draws random numbers from its key (False: `step` passes
    # the key to the reset alone and step_env gets None)
    step_uses_key: bool = True

    def reset(self, key: jax.Array, params: EnvParams):
        """New episode: ``(obs, state)``."""
        return self.reset_env(key, params)

    def step(self, key: jax.Array, state, action, params: EnvParams):
        """One control step with auto-reset: ``(obs, state, reward, terminated,
        truncated, info)``; after an episode ends ``obs`` and ``state`` are those of
        the new episode and ``info["final_obs"]`` the observation of the last state
        (as this environment, wrappers included, observes it)."""
        if self.step_uses_key:
            k_step, k_reset = jax.random.split(key)
        else:  # a deterministic step: the key is the reset's alone
            k_step, k_reset = None, key
        obs_st, st, reward, terminated, truncated, info = self.step_env(
            k_step, state, action, params)
        obs_re, st_re = self.reset_env(k_reset, params)
        done = terminated | truncated
        state = jax.tree_util.tree_map(
            lambda r, s: jnp.where(done, r, s), st_re, st)
        obs = jnp.where(done, obs_re, obs_st)
        return obs, state, reward, terminated, truncated, {**info, "final_obs": obs_st}

    @property
    def unwrapped(self) -> Environment:
        """The core under any wrappers."""
        return self

    def core_state(self, state) -> EnvState:
        """The core's `EnvState` inside this environment's state."""
        raise NotImplementedError

    def true_state(self, state) -> jax.Array:
        """The plant's true ``[x, x_dot, theta, theta_dot]`` (4,) of a state."""
        return self.core_state(state).state

    def reset_env(self, key, params):
        raise NotImplementedError

    def step_env(self, key, state, action, params):
        raise NotImplementedError


class CartPole(Environment):
    """The swing-up (Eq. 40) or balancing (Eq. 41) ``task``; static ``episode_seconds``
    (10), ``dt`` (0.02 s) and ``substeps`` (2 RK4 sub-steps).

    Observation ``[x, x_dot, sin th, cos th, th_dot]`` (5,). Action: the force [N],
    ``()`` or ``(1,)``, clipped to the plant's ``force_limit``, held for ``dt`` (exact
    friction). Reward (angle wrapped): Eq. (40) ``-0.1 (10 th^2 + x^2 + 0.05 th_d^2) -
    1000 [|x| > L]``; Eq. (41) ``-0.1 (5 th^2 + x^2 + 0.05 th_d^2) - 200 [|th| >
    theta_limit or |x| > L]``; either indicator terminates. ``info``: ``final_obs``,
    ``episode_return``, ``episode_length``, ``success`` (truncated, and for swing-up
    ``|th| < 0.1`` at the end), ``nonfinite`` (a non-finite state: kept, terminated, no
    penalty), ``plant_features`` (the plant on [-1, 1]), ``force`` (applied [N]),
    ``final_state`` (4,) and ``substates`` (substeps, 4), before any reset. A wrong
    action shape or dtype raises before tracing; ``+-inf`` is clipped."""

    def __init__(self, task: str = "swingup", *, episode_seconds: float = 10.0,
                 dt: float = 0.02, substeps: int = 2):
        if task not in TASKS:
            raise ValueError(f"task must be one of {TASKS}, got {task!r}")
        try:
            dt = float(dt)
            episode_seconds = float(episode_seconds)
        except (TypeError, ValueError) as err:
            raise TypeError(
                f"dt and episode_seconds must be floats [s], got {dt!r}, "
                f"{episode_seconds!r}") from err
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a finite value > 0 [s], got {dt!r}")
        max_steps = int(round(episode_seconds / dt)) if np.isfinite(
            episode_seconds) else 0
        if max_steps < 1:
            raise ValueError(
                f"episode_seconds = {episode_seconds!r} gives {max_steps} steps of "
                f"{dt} s; need at least 1")
        self.task = task
        self.dt = dt
        self.substeps = check_substeps(substeps)
        self.max_steps_in_episode = max_steps
        self.observation_size = OBS_SIZE
        self.step_uses_key = False

    def __repr__(self):
        return (f"CartPole(task={self.task!r}, dt={self.dt}, substeps={self.substeps}"
                f", max_steps_in_episode={self.max_steps_in_episode})")

    @property
    def default_params(self) -> EnvParams:
        """Table 3 ranges, the nominal base plant, Sec. 5.3.1's initial states, in
        the default float dtype (float64 under ``jax.enable_x64``)."""
        def arr(v):
            return jnp.asarray(v, dtype=float)

        ranges = table3_ranges()
        return EnvParams(
            ranges=jax.tree_util.tree_map(arr, ranges),
            base=jax.tree_util.tree_map(arr, CartPoleParams()),
            **{k: arr(v) for k, v in INITIAL_RANGES[self.task].items()},
            theta_limit=arr(0.35),
            randomise=jnp.asarray(True),
            max_steps_in_episode=self.max_steps_in_episode,
        )

    def core_state(self, state: EnvState) -> EnvState:
        return state

    # -- reset -----------------------------------------------------------------

    def reset_env(self, key: jax.Array, params: EnvParams):
        """New episode (Sec. 5.3.1): ``(obs (5,), EnvState)``."""
        dtype = jnp.result_type(params.x0)
        names = tuple(params.ranges.bounds)
        bounds = [params.ranges.bounds[n] for n in names]
        bounds += [getattr(params, r) for r in _STATE_RANGES]
        u = uniform16(key, len(bounds), dtype)
        draw = []
        for (lo, hi), ui in zip(bounds, u, strict=True):
            lo, hi = jnp.asarray(lo, dtype), jnp.asarray(hi, dtype)
            draw.append(lo + (hi - lo) * ui)
        sampled = dict(zip(names, draw, strict=False))
        s0 = jnp.stack(draw[len(names):])
        base = {n: jnp.asarray(getattr(params.base, n), dtype) for n in FIELD_NAMES}
        if "pole_inertia" not in sampled and params.ranges.uniform_inertia and (
                "pole_mass" in sampled or "pole_com" in sampled):
            sampled["pole_inertia"] = uniform_pole_inertia(
                sampled.get("pole_mass", base["pole_mass"]),
                sampled.get("pole_com", base["pole_com"]))
        plant = CartPoleParams.tree_unflatten(None, [
            jnp.where(params.randomise, sampled[n], base[n]) if n in sampled
            else base[n] for n in FIELD_NAMES])
        state = EnvState(state=s0, plant=plant, time=jnp.zeros((), jnp.int32),
                         episode_return=jnp.zeros((), dtype))
        return features(s0), state

    # -- step ------------------------------------------------------------------

    def reward(self, state: jax.Array, plant: CartPoleParams, params: EnvParams):
        """Eq. (40)/(41) on the post-step ``state`` (4,): ``(reward, terminated)``."""
        w, penalty = REWARD_WEIGHTS[self.task]
        x, th, th_dot = state[0], wrap_angle(state[2]), state[3]
        shaped = -0.1 * (w * th * th + x * x + 0.05 * th_dot * th_dot)
        terminated = jnp.abs(x) > plant.rail_half_length
        if self.task == "balance":
            terminated = terminated | (jnp.abs(th) > params.theta_limit)
        return shaped - jnp.where(terminated, penalty, 0.0), terminated

    def step_env(self, key: jax.Array, state: EnvState, action, params: EnvParams):
        """One control step without reset (``key`` unused, may be None: the core
        is deterministic). Returns ``(obs, state, reward, terminated, truncated,
        info)``; see the module docstring for ``info``."""
        del key
        action = check_action(action)
        plant = state.plant
        s = state.state
        limit = plant.force_limit
        force = jnp.clip(action.astype(s.dtype), -limit, limit)
        h = jnp.asarray(self.dt, s.dtype) / self.substeps
        subs = []
        new = s
        for _ in range(self.substeps):
            new = step_valid(plant, new, force, h, method="rk4", substeps=1,
                             friction="exact")
            subs.append(new)
        finite = jnp.isfinite(new)  # elementwise, not a reduction (no extra kernel)
        nonfinite = ~(finite[0] & finite[1] & finite[2] & finite[3])
        new = jnp.where(nonfinite, s, new)
        reward, terminated = self.reward(new, plant, params)
        terminated = terminated | nonfinite
        time = state.time + 1
        truncated = (time >= params.max_steps_in_episode) & ~terminated
        episode_return = state.episode_return + reward
        success = truncated
        if self.task == "swingup":
            success = success & (jnp.abs(wrap_angle(new[2])) < SUCCESS_ANGLE)
        info = dict(
            episode_return=episode_return,
            episode_length=time,
            success=success,
            nonfinite=nonfinite,
            plant_features=plant_features(plant, params.ranges),
            force=force,
            final_state=new,
            substates=jnp.where(nonfinite, s, jnp.stack(subs)),
        )
        out = EnvState(state=new, plant=plant, time=time,
                       episode_return=episode_return)
        return features(new), out, reward, terminated, truncated, info
