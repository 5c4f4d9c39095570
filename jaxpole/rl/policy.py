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
import functools
import os
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from jaxpole.controllers.base import Controller
from jaxpole.controllers.switching import balance_acts, make_switching
from jaxpole.dynamics import wrap_angle
from jaxpole.env import features
from jaxpole.rl.checkpoint import load_actor
from jaxpole.rl.history import frame_width, history_scale, make_frame, push, view
from jaxpole.rl.networks import DEFAULT_OBS_SCALE, Actor, actor_force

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
    history: int = 1
    friction: float = 0.0  # [N] feed-forward of `actor_force`
    actions: bool = False  # frames hold the applied action (`jaxpole.rl.history`)

    def net(self):
        return Actor(
            hidden=self.hidden,
            layer_norm=self.layer_norm,
            obs_scale=history_scale(self.obs_scale, self.history, self.actions),
        )

    def force(self, data: PolicyData, frames):
        """Force [N] for a history ``(..., w history)`` of frames, newest first."""
        a = self.net().apply(data.actor, frames)
        return actor_force(a, data.force_limit, self.friction)

    def __call__(self, data: PolicyData, state, obs, key):
        """``state = (history, fresh, last normalised force)``."""
        del key
        hist, fresh, last = state
        frame = make_frame(features(jnp.asarray(obs, jnp.float32)), last, self.actions)
        hist = push(hist, frame, fresh, self.history)
        force = self.force(data, hist)
        return force, (hist, jnp.zeros((), bool), force / data.force_limit)


@dataclasses.dataclass(frozen=True)
class _PolicyInit:
    size: int

    def __call__(self, data, key):
        del data, key
        z = jnp.zeros((), jnp.float32)
        return jnp.zeros((self.size,), jnp.float32), jnp.ones((), bool), z


def make_policy_controller(
    actor_params,
    *,
    hidden=(128, 200),
    layer_norm=False,
    obs_scale=DEFAULT_OBS_SCALE,
    force_limit=6.0,
    period=POLICY_PERIOD,
    history=1,
    friction=0.0,
    actions=False,
    name="ddpg",
) -> Controller:
    """A `Controller` running one actor on ``[x, x_dot, theta, theta_dot]``.

    With ``history = k > 1`` the actor sees the last k observations (newest first;
    the controller state holds them, filled with the first observation at start);
    with ``actions`` each frame also holds the normalised force the controller
    commanded in the period before it (0 before the first; `jaxpole.rl.history`).
    """
    act = _PolicyAct(
        hidden=tuple(hidden),
        layer_norm=bool(layer_norm),
        obs_scale=tuple(float(s) for s in obs_scale),
        history=int(history),
        friction=float(friction),
        actions=bool(actions),
    )
    data = PolicyData(
        actor=actor_params, force_limit=jnp.asarray(force_limit, jnp.float32)
    )
    return Controller(
        data=data,
        init_fn=_PolicyInit(frame_width(actions) * int(history)),
        act_fn=act,
        period=period,
        name=name,
    )


def controller_from_files(path_prefix: str, name: str | None = None) -> Controller:
    params, meta = load_actor(path_prefix)
    return make_policy_controller(
        params,
        hidden=tuple(meta.get("hidden", (128, 200))),
        layer_norm=bool(meta.get("layer_norm", False)),
        obs_scale=tuple(meta.get("obs_scale", DEFAULT_OBS_SCALE)),
        force_limit=float(meta.get("force_limit", 6.0)),
        period=float(meta.get("period", POLICY_PERIOD)),
        history=int(meta.get("obs_history", 1)),
        friction=float(meta.get("action_friction", 0.0)),
        actions=bool(meta.get("action_history", False)),
        name=name or f"ddpg_{meta.get('task', 'policy')}",
    )


def load_force_fn(path_prefix: str):
    """``(force, history, actions)``: ``force(frames)`` maps a history of ``k =
    history`` frames (newest first, with the applied action when ``actions``;
    `jaxpole.rl.history`) to the exported actor's force [N]; for running a frozen
    policy inside training (`TrainConfig.handover`)."""
    ctrl = controller_from_files(path_prefix)
    act = ctrl.act_fn
    return functools.partial(act.force, ctrl.data), act.history, act.actions


@struct.dataclass
class SharedHistoryState:
    """State of the shared-history composite: the history frames ``(w k,)``,
    newest first (`jaxpole.rl.history`); ``fresh`` (True until the first sample: the
    history is then filled with it); ``balancing`` (the balancing policy produced the
    last command), as in `jaxpole.controllers.switching.SwitchingState`; ``last``,
    the last command over the force limit (the action entry of the next frame)."""

    history: jax.Array
    fresh: jax.Array
    balancing: jax.Array
    last: jax.Array


@dataclasses.dataclass(frozen=True)
class _SharedHistoryInit:
    size: int

    def __call__(self, data, key):
        del data, key
        return SharedHistoryState(
            history=jnp.zeros((self.size,), jnp.float32),
            fresh=jnp.ones((), bool),
            balancing=jnp.zeros((), bool),
            last=jnp.zeros((), jnp.float32),
        )


@dataclasses.dataclass(frozen=True)
class _SharedHistoryAct:
    """Composite with one observation history shared by both policies; the switch
    rule of `jaxpole.controllers.switching` (``threshold``, ``release``, ``latch``)."""

    swing: _PolicyAct
    balance: _PolicyAct
    latch: bool = False

    def __call__(self, data, state: SharedHistoryState, obs, key):
        del key
        k = max(self.swing.history, self.balance.history)
        actions = self.swing.actions or self.balance.actions
        feats = features(jnp.asarray(obs, jnp.float32))
        hist = push(state.history, make_frame(feats, state.last, actions),
                    state.fresh, k)
        use_balance = balance_acts(
            jnp.abs(wrap_angle(obs[2])), state.balancing, data["threshold"],
            data["release"], self.latch,
        )
        seen = lambda p: view(hist, k, actions, p.history, p.actions)  # noqa: E731
        force = jnp.where(
            use_balance,
            self.balance.force(data["balance"], seen(self.balance)),
            self.swing.force(data["swing"], seen(self.swing)),
        )
        return force, SharedHistoryState(
            history=hist,
            fresh=jnp.zeros((), bool),
            balancing=use_balance,
            last=force / data["swing"].force_limit,
        )


def make_composite(
    swing_up: Controller,
    balance: Controller,
    threshold: float = 0.17,
    latch: bool = False,
    release: float | None = None,
) -> Controller:
    """Swing-up policy, balancing policy at ``abs(theta) < threshold`` (Sec. 4.2.2).

    Memoryless policies go through `jaxpole.controllers.switching.make_switching`
    (``latch`` and the hysteresis angle ``release`` are its options; the default is
    the paper's memoryless switch). Policies with an observation history share one
    history (so the balancing policy sees the recent past when it takes over;
    `SharedHistoryState`), with the same switch rule and options.
    """
    hs, hb = swing_up.act_fn.history, balance.act_fn.history
    actions = swing_up.act_fn.actions or balance.act_fn.actions
    switch = make_switching(  # validates the switch options
        swing_up, balance, threshold, latch=latch, release=release,
        name="ddpg_composite",
    )
    if hs == 1 and hb == 1 and not actions:
        return switch
    data = dict(
        swing=swing_up.data,
        balance=balance.data,
        threshold=jnp.asarray(switch.data.threshold, jnp.float32),
        release=jnp.asarray(switch.data.release, jnp.float32),
    )
    return Controller(
        data=data,
        init_fn=_SharedHistoryInit(frame_width(actions) * max(hs, hb)),
        act_fn=_SharedHistoryAct(swing_up.act_fn, balance.act_fn, latch=latch),
        period=swing_up.period,
        name="ddpg_composite",
    )


def load_policy(
    path: str | None = None,
    *,
    threshold: float = 0.17,
    latch: bool = False,
    release: float | None = None,
    sensors=None,
) -> Controller:
    """The composite DDPG controller from ``path`` (default: the shipped pair);
    ``threshold``, ``latch``, ``release`` as in `make_composite`.

    ``sensors``: a `jaxpole.plant.Realism` describing noisy sensors (e.g.
    ``paper_sensor_noise()``); the composite then acts on the estimate of the
    extended Kalman filter on the nominal plant told of them
    (`jaxpole.controllers.make_filtered`, period 0.01 s). None: the raw measurement.
    """
    path = SHIPPED if path is None else path
    if not os.path.isdir(path):
        raise FileNotFoundError(f"policy directory {path!r} not found")
    swing = controller_from_files(os.path.join(path, "swingup"), "ddpg_swingup")
    bal = controller_from_files(os.path.join(path, "balance"), "ddpg_balance")
    composite = make_composite(swing, bal, threshold, latch, release)
    if sensors is None:
        return composite
    from jaxpole.controllers.observer import make_filtered
    from jaxpole.params import nominal

    return make_filtered(composite, nominal(), sensors)
