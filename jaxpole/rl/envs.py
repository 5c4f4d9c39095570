"""The training environment of a run, composed from `jaxpole.env`'s core and wrappers.

`make_env(task, env_config)` returns ``(env, params)``::

    env = CartPole(task)                          # Eq. (40)/(41), Table 3 plants
    env = ObservationNoise(env, noise_variance)   # if noise_variance > 0 (Sec. 4.3)
    env = ObservationHistory(env, obs_history)    # if obs_history > 1
    env = Handover(env, balancer, 0.17)           # if handover (a frozen actor)
    params = env.default_params, with EnvConfig.start's initial-state ranges

Nothing in the trainer knows which wrappers are there: it sees ``reset``, ``step``
and ``observation_size``. `load_force_fn` makes a frozen exported actor a
``force_fn(obs) -> force [N]`` for `Handover`.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxpole import env as E
from jaxpole.rl.config import EnvConfig
from jaxpole.rl.networks import actor_force

HANDOVER_THRESHOLD = 0.17  # [rad] the composite's switch (Sec. 4.2.2)
# EnvConfig.start names -> EnvParams fields
_START = {"x": "x0", "x_dot": "v0", "theta": "theta0", "theta_dot": "theta_dot0"}


def load_force_fn(path_prefix: str):
    """``(force_fn, history)``: an exported actor (`jaxpole.rl.policy`) as
    ``force_fn(obs) -> force [N]`` reading the newest ``history`` frames of an
    observation history ``obs`` (any number of frames >= ``history``)."""
    from jaxpole.rl.policy import load_actor_checked

    params, meta, net = load_actor_checked(path_prefix)
    width = E.OBS_SIZE * int(meta.get("obs_history", 1))
    limit = float(meta["force_limit"])

    def force_fn(obs):
        return actor_force(net.apply(params, obs[..., :width]), limit)

    return force_fn, int(meta.get("obs_history", 1))


def make_env(task: str, env_config: EnvConfig | None = None):
    """``(env, params)`` of ``env_config`` (default `EnvConfig()`) for ``task``
    (module docstring)."""
    env_config = EnvConfig() if env_config is None else env_config
    env = E.CartPole(task)
    if env_config.noise_variance > 0:
        env = E.ObservationNoise(env, env_config.noise_variance)
    if env_config.obs_history > 1:
        env = E.ObservationHistory(env, env_config.obs_history)
    if env_config.handover is not None:
        force_fn, k = load_force_fn(env_config.handover)
        if k > env_config.obs_history:
            raise ValueError(
                f"EnvConfig.handover: the actor at {env_config.handover!r} reads "
                f"{k} observations, more than this run's obs_history = "
                f"{env_config.obs_history}")
        env = E.Handover(env, force_fn, HANDOVER_THRESHOLD)
    params = env.default_params
    changes = {_START[name]: jnp.asarray(rng, jnp.result_type(params.x0))
               for name, rng in env_config.start_ranges.items()}
    return env, params.replace(**changes)
