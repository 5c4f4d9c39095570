"""The cart-pole tasks as gymnax environments (gymnax >= 1.1, extra
``jaxpole[gymnax]``).

    import jaxpole.env as E
    env, params = E.make("CartPoleSwingUp-v0")      # or "CartPoleBalance-v0"
    obs, state = env.reset(key, params)
    obs, state, reward, terminated, truncated, info = env.step(key, state, a, params)

`GymnaxCartPole` runs any `jaxpole.env` environment under gymnax's own ``step``
(auto-reset, ``info["final_observation"]``, ``"discount"``). ``action="unit"``
(default) takes ``a`` in [-1, 1], shape ``(1,)``, the force ``a * force_limit`` [N];
``action="newton"`` the force in N. `GymnaxParams`: the core's `EnvParams` and the
traced sensor noise ``noise_std`` ``(obs,)`` (0.1, the paper's variance 0.01; 0:
exact)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from gymnax.environments import environment, spaces

from jaxpole.env.core import CartPole, Environment, EnvParams, check_action

ACTIONS = ("unit", "newton")
PAPER_NOISE_STD = 0.1  # sqrt of the paper's variance 0.01 (Sec. 4.3)


@struct.dataclass
class GymnaxParams:
    """Params of `GymnaxCartPole`: the core's, the observation noise, the limit.

    Attributes:
      env: the core's `EnvParams` (ranges, base plant, initial states, ...).
      noise_std: ``(obs,)`` std of the zero-mean Gaussian noise on the observation
        (0 = none).
      max_steps_in_episode: static int, gymnax's time limit (from the core).
    """

    env: EnvParams
    noise_std: jax.Array
    max_steps_in_episode: int = struct.field(pytree_node=False, default=500)


@struct.dataclass
class GymnaxState:
    """State of `GymnaxCartPole`: the wrapped env's state and gymnax's ``time``."""

    env_state: object
    time: jax.Array


class GymnaxCartPole(environment.Environment):
    """A `jaxpole.env` environment as a gymnax ``Environment``.

    Args:
      env: a `jaxpole.env.Environment` (default ``CartPole("swingup")``).
      action: ``"unit"`` ([-1, 1], scaled to the force bound) or ``"newton"``.
      noise_std: default of ``params.noise_std``: a scalar or ``(obs,)``.
      name: gymnax's ``name``.
    """

    def __init__(self, env: Environment | None = None, *, action: str = "unit",
                 noise_std=PAPER_NOISE_STD, name: str | None = None):
        super().__init__()
        env = CartPole("swingup") if env is None else env
        if not isinstance(env, Environment):
            raise TypeError(f"env must be a jaxpole.env Environment, got {type(env)}")
        if action not in ACTIONS:
            raise ValueError(f"action must be one of {ACTIONS}, got {action!r}")
        std = np.broadcast_to(np.asarray(noise_std, float), (env.observation_size,))
        if not np.all(np.isfinite(std)) or np.any(std < 0):
            raise ValueError(f"noise_std must be finite and >= 0, got {noise_std!r}")
        self.env = env
        self.action_units = action
        self._noise_std = std
        self._name = name or f"jaxpole-{type(env).__name__}"

    @property
    def name(self) -> str:
        return self._name

    @property
    def num_actions(self) -> int:
        return 1

    @property
    def default_params(self) -> GymnaxParams:
        p = self.env.default_params
        return GymnaxParams(env=p, noise_std=jnp.asarray(self._noise_std, float),
                            max_steps_in_episode=p.max_steps_in_episode)

    def _observe(self, key, obs, params):
        noise = jax.random.normal(key, obs.shape, obs.dtype)
        return obs + params.noise_std.astype(obs.dtype) * noise

    def _force(self, action, params):
        a = check_action(action)
        if self.action_units == "unit":
            limit = params.env.base.force_limit
            return jnp.clip(a, -1.0, 1.0) * jnp.asarray(limit, jnp.result_type(limit))
        return a

    def reset_env(self, key, params: GymnaxParams):
        k_env, k_obs = jax.random.split(key)
        obs, state = self.env.reset_env(k_env, params.env)
        return self._observe(k_obs, obs, params), GymnaxState(
            env_state=state, time=jnp.zeros((), jnp.int32))

    def step_env(self, key, state: GymnaxState, action, params: GymnaxParams):
        """gymnax's transition: ``(obs, state, reward, terminated, info)``; ``info``
        holds the core's entries (`jaxpole.env.core`) and ``discount``."""
        k_env, k_obs = jax.random.split(key)
        force = self._force(action, params)
        obs, env_state, reward, terminated, _, info = self.env.step_env(
            k_env, state.env_state, force, params.env)
        obs = self._observe(k_obs, obs, params)
        info = {**info, "discount": 1.0 - terminated.astype(reward.dtype)}
        return obs, GymnaxState(env_state=env_state, time=state.time + 1), reward, \
            terminated, info

    def is_terminated(self, state: GymnaxState, params: GymnaxParams) -> jax.Array:
        """Termination of the state itself (rail; balance also the angle)."""
        core = self.env.core_state(state.env_state)
        _, terminated = self.env.unwrapped.reward(core.state, core.plant, params.env)
        return terminated

    def action_space(self, params: GymnaxParams | None = None) -> spaces.Box:
        if self.action_units == "unit":
            return spaces.Box(-1.0, 1.0, (1,), jnp.float32)
        limit = float((params or self.default_params).env.base.force_limit)
        return spaces.Box(-limit, limit, (1,), jnp.float32)

    def observation_space(self, params: GymnaxParams | None = None) -> spaces.Box:
        return spaces.Box(-jnp.inf, jnp.inf, (self.env.observation_size,),
                          jnp.float32)

    def state_space(self, params: GymnaxParams | None = None):
        raise NotImplementedError("the state is a pytree of the wrapped env's states")


REGISTRY = {
    "CartPoleSwingUp-v0": "swingup",
    "CartPoleBalance-v0": "balance",
}


def make(env_id: str, *, action: str = "unit", noise_std=PAPER_NOISE_STD,
         **core_kwargs):
    """``(env, params)`` like ``gymnax.make``: ``env_id`` in `REGISTRY`;
    ``core_kwargs`` (``episode_seconds``, ``dt``, ``substeps``) go to `CartPole`."""
    if env_id not in REGISTRY:
        raise ValueError(
            f"unknown environment {env_id!r}; registered: {sorted(REGISTRY)}")
    env = GymnaxCartPole(CartPole(REGISTRY[env_id], **core_kwargs), action=action,
                         noise_std=noise_std, name=env_id)
    return env, env.default_params
