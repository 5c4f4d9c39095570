"""Trained DDPG actors as controllers (the same contract as the model-based ones).

`make_policy_controller` wraps one actor: its ``act`` takes the measured state
``[x, x_dot, theta, theta_dot]`` (noisy, as `jaxpole.plant.measure` gives it), forms the
paper's observation ``[x, x_dot, sin th, cos th, th_dot]`` (and with ``history = k``
the last k of them, newest first, `jaxpole.env.history`), runs the actor and returns
``tanh(.) * force_limit`` [N]; ``period = 0.02`` s (the policy's training step), so
the rollout holds the force between samples.

`load_actor_checked` reads an exported actor and checks its metadata (finite
positive ``force_limit`` and ``period``, ``hidden``, ``layer_norm``, ``obs_history``,
``obs_scale``) against its weights before anything runs: a wrong ``hidden`` or a
``force_limit: -6`` is a ``ValueError`` naming the file and the field at load time.
Loaded for a role (``task="balance"``: a hand-over balancer, the composite's
balancing half; ``task="swingup"``), an actor whose metadata names another task is
refused the same way.

`load_policy(path=None)` returns the composite controller of Sec. 4.2.2: the swing-up
policy, switching to the balancing policy at ``abs(theta) < 0.17`` rad
(`jaxpole.controllers.switching`). ``path`` is a directory holding
``swingup.npz/.json`` and ``balance.npz/.json`` (written by `export_policy`); without
it the pair shipped in ``jaxpole/policies/`` is loaded.
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from jaxpole.controller import SWITCH_ANGLE, Controller
from jaxpole.controllers.switching import balance_acts, make_switching
from jaxpole.dynamics import wrap_angle
from jaxpole.env import OBS_SIZE, features
from jaxpole.env.history import push, view
from jaxpole.rl.checkpoint import load_actor
from jaxpole.rl.networks import DEFAULT_OBS_SCALE, Actor, actor_force

POLICY_TASKS = ("swingup", "balance")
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

    def net(self):
        return Actor(hidden=self.hidden, layer_norm=self.layer_norm,
                     obs_scale=self.obs_scale * self.history)

    def force(self, data: PolicyData, frames):
        """Force [N] for a history ``(..., 5 history)`` of frames, newest first."""
        return actor_force(self.net().apply(data.actor, frames), data.force_limit)

    def __call__(self, data: PolicyData, state, obs, key):
        """``state = (history, fresh)``."""
        del key
        hist, fresh = state
        hist = push(hist, features(jnp.asarray(obs, jnp.float32)), fresh,
                    self.history)
        return self.force(data, hist), (hist, jnp.zeros((), bool))


@dataclasses.dataclass(frozen=True)
class _PolicyInit:
    size: int

    def __call__(self, data, key):
        del data, key
        return jnp.zeros((self.size,), jnp.float32), jnp.ones((), bool)


def make_policy_controller(actor_params, *, hidden=(128, 200), layer_norm=False,
                           obs_scale=DEFAULT_OBS_SCALE, force_limit=6.0,
                           period=POLICY_PERIOD, history=1,
                           name="ddpg") -> Controller:
    """A `Controller` running one actor on ``[x, x_dot, theta, theta_dot]``; with
    ``history = k > 1`` the actor sees the last k observations (newest first; the
    controller state holds them, filled with the first observation at start)."""
    act = _PolicyAct(hidden=tuple(hidden), layer_norm=bool(layer_norm),
                     obs_scale=tuple(float(s) for s in obs_scale),
                     history=int(history))
    data = PolicyData(actor=actor_params,
                      force_limit=jnp.asarray(force_limit, jnp.float32))
    return Controller(data=data, init_fn=_PolicyInit(OBS_SIZE * int(history)),
                      act_fn=act, period=period, name=name)


def _check_meta(path_prefix: str, meta: dict) -> dict:
    where = f"policy {path_prefix + '.json'!r}"

    def bad(field, allowed):
        raise ValueError(f"{where}: {field} = {meta.get(field)!r} is invalid: "
                         f"{allowed}")

    def real(v):
        return (isinstance(v, int | float) and not isinstance(v, bool)
                and math.isfinite(v))

    out = dict(
        hidden=meta.get("hidden", [128, 200]),
        layer_norm=meta.get("layer_norm", False),
        obs_scale=meta.get("obs_scale", list(DEFAULT_OBS_SCALE)),
        obs_history=meta.get("obs_history", 1),
        force_limit=meta.get("force_limit", 6.0),
        period=meta.get("period", POLICY_PERIOD),
    )
    meta = dict(meta, **out)
    if not (isinstance(out["hidden"], list) and out["hidden"] and all(
            isinstance(h, int) and not isinstance(h, bool) and h > 0
            for h in out["hidden"])):
        bad("hidden", "must be a non-empty list of positive ints")
    if not isinstance(out["layer_norm"], bool):
        bad("layer_norm", "must be true or false")
    if not (isinstance(out["obs_scale"], list) and len(out["obs_scale"]) == OBS_SIZE
            and all(real(s) for s in out["obs_scale"])):
        bad("obs_scale", f"must be {OBS_SIZE} finite numbers")
    h = out["obs_history"]
    if not (isinstance(h, int) and not isinstance(h, bool) and h >= 1):
        bad("obs_history", "must be an int >= 1")
    for field in ("force_limit", "period"):
        if not (real(out[field]) and out[field] > 0):
            bad(field, "must be a finite number > 0")
    for field, neutral in (("action_history", False), ("action_friction", 0.0)):
        if meta.get(field, neutral) != neutral:
            bad(field, f"is not supported any more (must be {neutral!r} or absent)")
    return out


def check_task(path_prefix: str, meta: dict, task: str | None) -> None:
    """Raise ``ValueError`` naming the file when the metadata's ``task`` is not
    ``task`` (the role the actor is loaded for: ``"swingup"`` or ``"balance"``);
    a ``task`` absent from the metadata contradicts nothing. ``task`` None: any."""
    if task is None:
        return
    if task not in POLICY_TASKS:
        raise ValueError(f"task = {task!r} is invalid: must be one of "
                         f"{POLICY_TASKS} or None")
    found = meta.get("task", task)
    if found != task:
        raise ValueError(
            f"policy {path_prefix + '.json'!r}: task = {found!r}, but it is loaded "
            f"as the {task} actor: a {found!r} actor cannot play that role (check "
            "which file goes where)")


def load_actor_checked(path_prefix: str, task: str | None = None):
    """``(params, meta, net)``: an exported actor, its checked metadata (the six
    architecture fields filled with their defaults where absent) and the flax
    `Actor` it runs in. ``task`` (``"swingup"`` / ``"balance"``): the role it is
    loaded for, which its metadata's ``task`` must not contradict (`check_task`).
    Raises ``FileNotFoundError`` for missing files and ``ValueError`` for metadata
    that is invalid, of another task, or does not fit the weights."""
    params, raw = load_actor(path_prefix)
    check_task(path_prefix, raw, task)
    meta = _check_meta(path_prefix, raw)
    net = Actor(hidden=tuple(meta["hidden"]), layer_norm=meta["layer_norm"],
                obs_scale=tuple(float(s) for s in meta["obs_scale"])
                * meta["obs_history"])
    want = jax.eval_shape(net.init, jax.random.key(0),
                          jnp.zeros((OBS_SIZE * meta["obs_history"],), jnp.float32))
    shapes = lambda t: jax.tree_util.tree_map(lambda x: tuple(x.shape), t)  # noqa
    try:
        same = shapes(want) == shapes(params)
    except Exception:  # noqa: BLE001 - a different tree is a mismatch too
        same = False
    if not same:
        raise ValueError(
            f"policy {path_prefix!r}: the weights in its .npz do not fit the "
            f"architecture its .json names (hidden = {meta['hidden']}, layer_norm = "
            f"{meta['layer_norm']}, obs_history = {meta['obs_history']}): expected "
            f"{shapes(want)}, found {shapes(params)}")
    return params, dict(raw, **meta), net


def controller_from_files(path_prefix: str, name: str | None = None, *,
                          task: str | None = None) -> Controller:
    """The exported actor at ``path_prefix`` as a `Controller` (checked at load,
    `load_actor_checked`, against ``task`` when given)."""
    params, meta, _ = load_actor_checked(path_prefix, task)
    return make_policy_controller(
        params, hidden=tuple(meta["hidden"]), layer_norm=meta["layer_norm"],
        obs_scale=tuple(meta["obs_scale"]), force_limit=float(meta["force_limit"]),
        period=float(meta["period"]), history=int(meta["obs_history"]),
        name=name or f"ddpg_{meta.get('task', 'policy')}",
    )


@struct.dataclass
class SharedHistoryState:
    """State of the shared-history composite: the history ``(5 k,)``, newest first;
    ``fresh`` (True until the first sample: the history is then filled with it);
    ``balancing`` (the balancing policy produced the last command), as in
    `jaxpole.controllers.switching.SwitchingState`."""

    history: jax.Array
    fresh: jax.Array
    balancing: jax.Array


@dataclasses.dataclass(frozen=True)
class _SharedHistoryInit:
    size: int

    def __call__(self, data, key):
        del data, key
        return SharedHistoryState(history=jnp.zeros((self.size,), jnp.float32),
                                  fresh=jnp.ones((), bool),
                                  balancing=jnp.zeros((), bool))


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
        hist = push(state.history, features(jnp.asarray(obs, jnp.float32)),
                    state.fresh, k)
        use_balance = balance_acts(
            jnp.abs(wrap_angle(obs[2])), state.balancing, data["threshold"],
            data["release"], self.latch,
        )
        force = jnp.where(
            use_balance,
            self.balance.force(data["balance"], view(hist, k, self.balance.history)),
            self.swing.force(data["swing"], view(hist, k, self.swing.history)),
        )
        return force, SharedHistoryState(history=hist, fresh=jnp.zeros((), bool),
                                         balancing=use_balance)


def make_composite(swing_up: Controller, balance: Controller,
                   threshold: float = SWITCH_ANGLE, latch: bool = False,
                   release: float | None = None) -> Controller:
    """Swing-up policy, balancing policy at ``abs(theta) < threshold`` (Sec. 4.2.2).

    Memoryless policies go through `jaxpole.controllers.switching.make_switching`
    (``latch`` and the hysteresis angle ``release`` are its options; the default is
    the paper's memoryless switch). Policies with an observation history share one
    history (so the balancing policy sees the recent past when it takes over;
    `SharedHistoryState`), with the same switch rule and options.
    """
    hs, hb = swing_up.act_fn.history, balance.act_fn.history
    switch = make_switching(  # validates the switch options
        swing_up, balance, threshold, latch=latch, release=release,
        name="ddpg_composite",
    )
    if hs == 1 and hb == 1:
        return switch
    data = dict(
        swing=swing_up.data,
        balance=balance.data,
        threshold=jnp.asarray(switch.data.threshold, jnp.float32),
        release=jnp.asarray(switch.data.release, jnp.float32),
    )
    return Controller(
        data=data,
        init_fn=_SharedHistoryInit(OBS_SIZE * max(hs, hb)),
        act_fn=_SharedHistoryAct(swing_up.act_fn, balance.act_fn, latch=latch),
        period=swing_up.period,
        name="ddpg_composite",
    )


def load_policy(path: str | None = None, *, threshold: float = SWITCH_ANGLE,
                latch: bool = False, release: float | None = None,
                sensors=None) -> Controller:
    """The composite DDPG controller from ``path`` (default: the shipped pair);
    ``threshold``, ``latch``, ``release`` as in `make_composite`. Both actors'
    metadata is checked against their weights at load (`load_actor_checked`).

    ``sensors``: a `jaxpole.plant.Realism` describing noisy sensors (e.g.
    ``paper_sensor_noise()``); the composite then acts on the estimate of the
    extended Kalman filter on the nominal plant told of them
    (`jaxpole.controllers.make_filtered`, period 0.01 s). None: the raw measurement.
    """
    path = SHIPPED if path is None else path
    if not os.path.isdir(path):
        raise FileNotFoundError(f"policy directory {path!r} not found")
    swing = controller_from_files(os.path.join(path, "swingup"), "ddpg_swingup",
                                  task="swingup")
    bal = controller_from_files(os.path.join(path, "balance"), "ddpg_balance",
                                task="balance")
    composite = make_composite(swing, bal, threshold, latch, release)
    if sensors is None:
        return composite
    from jaxpole.controllers.observer import make_filtered
    from jaxpole.params import nominal

    return make_filtered(composite, nominal(), sensors)
