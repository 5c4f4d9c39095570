"""Trained DDPG actors as controllers (the same contract as the model-based ones).

`make_policy_controller` wraps one actor: its ``act`` takes the measured state
``[x, x_dot, theta, theta_dot]`` (noisy, as `jaxpole.plant.measure` gives it), forms the
paper's observation ``[x, x_dot, sin th, cos th, th_dot]``, runs the actor and returns
``tanh(.) * force_limit`` [N]; ``period = 0.02`` s (the policy's training step), so the
rollout holds the force between samples.

`load_policy(path=None)` returns the composite controller of Sec. 4.2.2: the swing-up
policy, switching to the balancing policy at ``abs(theta) < 0.17`` rad
(`jaxpole.controllers.switching.make_switching`). ``path`` is a directory holding
``swingup.npz/.json`` and ``balance.npz/.json`` (written by `export_policy`); without
it the pair shipped in ``jaxpole/policies/`` is loaded.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from jaxpole.controllers.base import Controller, make_controller
from jaxpole.env import features
from jaxpole.rl.checkpoint import load_actor
from jaxpole.rl.networks import DEFAULT_OBS_SCALE, Actor

SHIPPED = os.path.join(os.path.dirname(os.path.dirname(__file__)), "policies")
POLICY_PERIOD = 0.02  # [s]


@struct.dataclass
class PolicyData:
    actor: Any  # flax params
    force_limit: jax.Array  # [N]


@dataclasses.dataclass(frozen=True)
class _PolicyAct:
    """Hashable act (same architecture -> same function -> no retrace)."""

    hidden: tuple
    layer_norm: bool
    obs_scale: tuple

    def __call__(self, data: PolicyData, obs):
        net = Actor(
            hidden=self.hidden, layer_norm=self.layer_norm, obs_scale=self.obs_scale
        )
        a = net.apply(data.actor, features(jnp.asarray(obs, jnp.float32)))
        return a * data.force_limit


def make_policy_controller(
    actor_params,
    *,
    hidden=(128, 200),
    layer_norm=False,
    obs_scale=DEFAULT_OBS_SCALE,
    force_limit=6.0,
    period=POLICY_PERIOD,
    name="ddpg",
) -> Controller:
    """A `Controller` running one actor on ``[x, x_dot, theta, theta_dot]``."""
    act = _PolicyAct(
        hidden=tuple(hidden),
        layer_norm=bool(layer_norm),
        obs_scale=tuple(float(s) for s in obs_scale),
    )
    data = PolicyData(
        actor=actor_params, force_limit=jnp.asarray(force_limit, jnp.float32)
    )
    return make_controller(act, data, period=period, name=name)


def controller_from_files(path_prefix: str, name: str | None = None) -> Controller:
    params, meta = load_actor(path_prefix)
    return make_policy_controller(
        params,
        hidden=tuple(meta.get("hidden", (128, 200))),
        layer_norm=bool(meta.get("layer_norm", False)),
        obs_scale=tuple(meta.get("obs_scale", DEFAULT_OBS_SCALE)),
        force_limit=float(meta.get("force_limit", 6.0)),
        period=float(meta.get("period", POLICY_PERIOD)),
        name=name or f"ddpg_{meta.get('task', 'policy')}",
    )


def make_composite(
    swing_up: Controller,
    balance: Controller,
    threshold: float = 0.17,
    latch: bool = False,
) -> Controller:
    """Swing-up policy, balancing policy at ``abs(theta) < threshold`` (Sec. 4.2.2)."""
    from jaxpole.controllers.switching import make_switching

    return make_switching(
        swing_up, balance, threshold, latch=latch, name="ddpg_composite"
    )


def load_policy(
    path: str | None = None, *, threshold: float = 0.17, latch: bool = False
) -> Controller:
    """The composite DDPG controller from ``path`` (default: the shipped pair)."""
    path = SHIPPED if path is None else path
    if not os.path.isdir(path):
        raise FileNotFoundError(f"policy directory {path!r} not found")
    swing = controller_from_files(os.path.join(path, "swingup"), "ddpg_swingup")
    bal = controller_from_files(os.path.join(path, "balance"), "ddpg_balance")
    return make_composite(swing, bal, threshold, latch)
