"""The training environment of a run, composed from `jaxpole.env`'s core and wrappers.

`make_env(task, env_config, balancer=None)` returns ``(env, params)``::

    env = CartPole(task)                          # Eq. (40)/(41), Table 3 plants
    env = HangingStarts(env, hanging_starts)      # if hanging_starts > 0
    env = ObservationNoise(env, sensor_noise_std ** 2,  # if sensor_noise_std: on
                           space="state")         # the measured state (a rig's)
    env = ObservationNoise(env, noise_variance)   # if noise_variance > 0 (Sec. 4.3)
    env = ObservationHistory(env, obs_history)    # if obs_history > 1
    env = Handover(env, balancer.apply,           # if a balancer is given
                   balancer.weights, threshold=0.17)
    params = env.default_params, with EnvConfig.start's initial-state ranges

Nothing in the trainer knows which wrappers are there: it sees ``reset``, ``step``
and ``observation_size``. A `Balancer` is a frozen balancing actor as a value: its
architecture (`ActorForce`) static, its weights the leaves of a pytree. `Handover`
keeps the weights in the env params (`jaxpole.env.HandoverParams.weights`), so
they are data of the compiled program, not constants: balancers of one
architecture share one program, and the seeds of a sweep can each have their own
(``params.replace(weights=...)``, or vmapped). `load_balancer` reads an exported
actor (a path, read once where a command line names it) as a `Balancer`.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any

import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxpole import env as E
from jaxpole.controller import SWITCH_ANGLE
from jaxpole.rl.config import EnvConfig
from jaxpole.rl.networks import DEFAULT_OBS_SCALE, Actor, actor_force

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


@struct.dataclass
class Balancer:
    """A frozen balancing actor as a value (a pytree): ``weights`` (its flax
    variables) are the leaves, ``apply`` (an `ActorForce`: the architecture, the
    frames it reads and its force bound [N]) is static. `make_env` /
    `jaxpole.rl.train.make_train` put it in the swing-up environment (the
    `Handover` wrapper, the weights in the env params); balancers with equal
    ``apply`` share one compiled program."""

    weights: Any
    apply: ActorForce = struct.field(pytree_node=False)

    @property
    def history(self) -> int:
        """The number of newest observation frames it reads."""
        return self.apply.width // E.OBS_SIZE

    def describe(self) -> dict:
        """Its architecture as JSON values (for a run's records)."""
        net = self.apply.net
        return dict(hidden=list(net.hidden), layer_norm=bool(net.layer_norm),
                    obs_history=self.history,
                    force_limit=float(self.apply.force_limit))

    def controller(self, name: str = "ddpg_balance"):
        """The balancer as a policy `Controller` (`make_policy_controller`)."""
        from jaxpole.rl.policy import make_policy_controller

        net = self.apply.net
        return make_policy_controller(
            self.weights, hidden=tuple(net.hidden), layer_norm=net.layer_norm,
            obs_scale=tuple(net.obs_scale)[:E.OBS_SIZE],
            force_limit=self.apply.force_limit, history=self.history, name=name)


def actor_force_of(config, force_limit: float) -> ActorForce:
    """The `ActorForce` of the actors ``config`` (a `TrainConfig`) trains, with the
    force bound ``force_limit`` [N] of its environment (`env_force_limit`)."""
    k = config.env.obs_history
    net = Actor(hidden=tuple(config.hidden), layer_norm=config.layer_norm,
                obs_scale=tuple(DEFAULT_OBS_SCALE) * k)
    return ActorForce(net=net, width=E.OBS_SIZE * k, force_limit=float(force_limit))


def env_force_limit(params) -> float:
    """The force bound [N] the trainer scales the actions by: the env params'
    base plant's (`jaxpole.rl.train`)."""
    return float(params.base.force_limit)


def load_balancer(path_prefix: str) -> Balancer:
    """The exported actor (`jaxpole.rl.policy`) at ``path_prefix`` as a `Balancer`.
    Raises ``ValueError`` naming the path when its ``.npz`` / ``.json`` are not
    there, and as `load_actor_checked` when they do not fit together."""
    from jaxpole.rl.policy import load_actor_checked

    for ext in (".npz", ".json"):
        if not os.path.isfile(path_prefix + ext):
            raise ValueError(
                f"balancer {path_prefix!r} is invalid: no exported actor there "
                f"({path_prefix + ext!r} not found); export one with `jaxpole "
                "train --task balance`")
    weights, meta, net = load_actor_checked(path_prefix, task="balance")
    history = int(meta.get("obs_history", 1))
    return Balancer(weights=weights, apply=ActorForce(
        net=net, width=E.OBS_SIZE * history, force_limit=float(meta["force_limit"])))


def make_env(task: str, env_config: EnvConfig | None = None,
             balancer: Balancer | None = None):
    """``(env, params)`` of ``env_config`` (default `EnvConfig()`) for ``task``
    (module docstring); with a ``balancer`` (swing-up only) ``params`` is
    `HandoverParams` holding its weights. Raises ``ValueError`` for a balancer
    that reads more frames than ``env_config.obs_history``."""
    env_config = EnvConfig() if env_config is None else env_config
    if balancer is not None:
        if not isinstance(balancer, Balancer):
            raise TypeError(f"balancer must be a jaxpole.rl.envs.Balancer (e.g. "
                            f"load_balancer(path)), got {type(balancer).__name__}")
        if task != "swingup":
            raise ValueError(f"balancer: the hand-over is for the swing-up task, got "
                             f"task {task!r}")
        if balancer.history > env_config.obs_history:
            raise ValueError(
                f"balancer: it reads {balancer.history} observations, more than "
                f"this run's obs_history = {env_config.obs_history}")
    env = E.CartPole(task, substeps=env_config.substeps)
    if env_config.hanging_starts:
        env = E.HangingStarts(env, env_config.hanging_starts)
    if env_config.filtered_episodes:
        env = E.FilteredObservation(env, fraction=env_config.filtered_episodes)
    if env_config.sensor_noise_std is not None:
        env = E.ObservationNoise(env, np.square(env_config.sensor_noise_std),
                                 space="state")
    if env_config.noise_variance > 0:
        env = E.ObservationNoise(env, env_config.noise_variance)
    if env_config.obs_history > 1:
        env = E.ObservationHistory(env, env_config.obs_history)
    if balancer is not None:
        env = E.Handover(env, balancer.apply, balancer.weights,
                         threshold=SWITCH_ANGLE)
    params = env.default_params
    changes = {_START[name]: jnp.asarray(rng, jnp.result_type(params.x0))
               for name, rng in env_config.start_ranges.items()}
    return env, params.replace(**changes)
