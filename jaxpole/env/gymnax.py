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
traced sensor noise ``noise_variance`` ``(obs,)`` (the paper's
`jaxpole.plant.PAPER_NOISE_VARIANCE`; 0: exact))."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from gymnax.environments import environment, spaces

from jaxpole.env.core import CartPole, Environment, EnvParams, check_action
from jaxpole.plant import PAPER_NOISE_VARIANCE

ACTIONS = ("unit", "newton")


@struct.dataclass
class GymnaxParams:
    """Params of `GymnaxCartPole`: the core's, the observation noise, the limit.

    Attributes:
      env: the core's `EnvParams` (ranges, base plant, initial states, ...).
      noise_variance: ``(obs,)`` variance of the zero-mean Gaussian noise on the
        observation (0 = none).
      max_steps_in_episode: static int, gymnax's time limit (from the core).
    """

    env: EnvParams
    noise_variance: jax.Array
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
      noise_variance: default of ``params.noise_variance``: a scalar or ``(obs,)``.
      name: gymnax's ``name``.
    """

    def __init__(self, env: Environment | None = None, *, action: str = "unit",
                 noise_variance=PAPER_NOISE_VARIANCE, name: str | None = None):
        super().__init__()
        env = CartPole("swingup") if env is None else env
        if not isinstance(env, Environment):
            raise TypeError(f"env must be a jaxpole.env Environment, got {type(env)}")
        if action not in ACTIONS:
            raise ValueError(f"action must be one of {ACTIONS}, got {action!r}")
        var = np.broadcast_to(np.asarray(noise_variance, float),
                              (env.observation_size,))
        if not np.all(np.isfinite(var)) or np.any(var < 0):
            raise ValueError(
                f"noise_variance must be finite and >= 0, got {noise_variance!r}")
        self.env = env
        self.action_units = action
        self._noise_variance = var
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
        return GymnaxParams(env=p,
                            noise_variance=jnp.asarray(self._noise_variance, float),
                            max_steps_in_episode=p.max_steps_in_episode)

    def _observe(self, key, obs, params):
        noise = jax.random.normal(key, obs.shape, obs.dtype)
        return obs + jnp.sqrt(params.noise_variance.astype(obs.dtype)) * noise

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


def make(env_id: str, *, action: str = "unit", noise_variance=PAPER_NOISE_VARIANCE,
         **core_kwargs):
    """``(env, params)`` like ``gymnax.make``: ``env_id`` in `REGISTRY`;
    ``core_kwargs`` (``episode_seconds``, ``dt``, ``substeps``) go to `CartPole`."""
    if env_id not in REGISTRY:
        raise ValueError(
            f"unknown environment {env_id!r}; registered: {sorted(REGISTRY)}")
    env = GymnaxCartPole(CartPole(REGISTRY[env_id], **core_kwargs), action=action,
                         noise_variance=noise_variance, name=env_id)
    return env, env.default_params
