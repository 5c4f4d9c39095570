"""The training environment of a run, composed from `jaxpole.env`'s core and wrappers.

`make_env(task, env_config)` returns ``(env, params)``::

    env = CartPole(task)                          # Eq. (40)/(41), Table 3 plants
    env = HangingStarts(env, hanging_starts)      # if hanging_starts > 0
    env = ObservationNoise(env, sensor_noise_std ** 2,  # if sensor_noise_std: on
                           space="state")         # the measured state (a rig's)
    env = ObservationNoise(env, noise_variance)   # if noise_variance > 0 (Sec. 4.3)
    env = ObservationHistory(env, obs_history)    # if obs_history > 1
    env = Handover(env, apply_fn, weights,        # if handover (a frozen actor)
                   threshold=0.17)
    params = env.default_params, with EnvConfig.start's initial-state ranges

Nothing in the trainer knows which wrappers are there: it sees ``reset``, ``step``
and ``observation_size``. `load_balancer` reads a frozen exported actor as
``(apply_fn, weights, history)``: the pure ``apply_fn(weights, obs) -> force [N]``
and its weights, which `Handover` keeps in the env params (`HandoverParams.weights`),
so the balancer is data of the compiled program, not a constant: balancers of one
architecture share one program (and its persistent-cache entry), and vmapped seeds
can each have their own (``params.replace(weights=...)``).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from jaxpole import env as E
from jaxpole.rl.config import EnvConfig
from jaxpole.rl.networks import DEFAULT_OBS_SCALE, Actor, actor_force

HANDOVER_THRESHOLD = 0.17  # [rad] the composite's switch (Sec. 4.2.2)
# the training episodes' time limit in control steps (`make_env`'s core: 10 s of
# 0.02 s steps)
EPISODE_STEPS = E.CartPole().max_steps_in_episode
# EnvConfig.start names -> EnvParams fields
_START = {"x": "x0", "x_dot": "v0", "theta": "theta0", "theta_dot": "theta_dot0"}


@dataclasses.dataclass(frozen=True)
class ActorForce:
    """``apply_fn(weights, obs) -> force [N]`` of an exported actor architecture:
    ``actor_force(net.apply(weights, obs[..., :width]), force_limit)``, reading the
    newest ``width = 5 * obs_history`` entries of an observation history ``obs``
    ``(..., 5 k)``, ``k >= obs_history``. Hashable and picklable; a static part of
    the program (the architecture, ``width`` and ``force_limit``): balancers equal
    in these share one program, their weights being data."""

    net: Actor
    width: int
    force_limit: float  # [N]

    def __call__(self, weights, obs):
        return actor_force(self.net.apply(weights, obs[..., :self.width]),
                           self.force_limit)


EXPORT_FORCE_LIMIT = 6.0  # [N] the force bound an exported actor is saved with


def actor_force_of(config) -> ActorForce:
    """The `ActorForce` of the actors ``config`` (a `TrainConfig`) trains, as
    `load_balancer` builds it for their export: to hand over to a balancer while
    it is still training (`jaxpole.rl.pair.train_pair`)."""
    k = config.env.obs_history
    net = Actor(hidden=tuple(config.hidden), layer_norm=config.layer_norm,
                obs_scale=tuple(DEFAULT_OBS_SCALE) * k)
    return ActorForce(net=net, width=E.OBS_SIZE * k, force_limit=EXPORT_FORCE_LIMIT)


def load_balancer(path_prefix: str):
    """``(apply_fn, weights, history)`` of an exported actor (`jaxpole.rl.policy`):
    ``apply_fn`` an `ActorForce` (``apply_fn(weights, obs) -> force [N]``),
    ``weights`` its flax variables (float32 arrays), ``history`` the number of
    newest frames it reads. Raises as `load_actor_checked`."""
    from jaxpole.rl.config import check_handover
    from jaxpole.rl.policy import load_actor_checked

    check_handover(path_prefix)
    weights, meta, net = load_actor_checked(path_prefix)
    history = int(meta.get("obs_history", 1))
    apply_fn = ActorForce(net=net, width=E.OBS_SIZE * history,
                          force_limit=float(meta["force_limit"]))
    return apply_fn, weights, history


def make_env(task: str, env_config: EnvConfig | None = None, balancer=None):
    """``(env, params)`` of ``env_config`` (default `EnvConfig()`) for ``task``
    (module docstring); with a handover ``params`` is `HandoverParams` holding the
    balancer's weights. ``balancer`` ``(apply_fn, weights, history)`` replaces the
    actor `load_balancer` would read from ``env_config.handover`` (which then
    need not exist yet)."""
    env_config = EnvConfig() if env_config is None else env_config
    env = E.CartPole(task)
    if env_config.hanging_starts:
        env = E.HangingStarts(env, env_config.hanging_starts)
    if env_config.sensor_noise_std is not None:
        env = E.ObservationNoise(env, np.square(env_config.sensor_noise_std),
                                 space="state")
    if env_config.noise_variance > 0:
        env = E.ObservationNoise(env, env_config.noise_variance)
    if env_config.obs_history > 1:
        env = E.ObservationHistory(env, env_config.obs_history)
    if env_config.handover is not None:
        apply_fn, weights, k = (load_balancer(env_config.handover)
                                if balancer is None else balancer)
        if k > env_config.obs_history:
            raise ValueError(
                f"EnvConfig.handover: the actor at {env_config.handover!r} reads "
                f"{k} observations, more than this run's obs_history = "
                f"{env_config.obs_history}")
        env = E.Handover(env, apply_fn, weights, threshold=HANDOVER_THRESHOLD)
    params = env.default_params
    changes = {_START[name]: jnp.asarray(rng, jnp.result_type(params.x0))
               for name, rng in env_config.start_ranges.items()}
    return env, params.replace(**changes)
