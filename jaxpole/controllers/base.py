"""The controller contract and the simplest controllers.

A controller is a pair of pure functions (DESIGN.md, "Core contracts"):

    init(key) -> ctrl_state
    act(ctrl_state, obs, key) -> (force, ctrl_state)

``obs`` is the *measured* state ``[x, x_dot, theta, theta_dot]`` (noisy, quantised as
the sensors give it) and ``force`` [N] is what the controller commands, feed-forward
included; the rollout applies the force bound.

`Controller` packages the pair as a pytree: its ``data`` (gains, an identified model,
network weights) are leaves, while the two functions and the sample ``period`` are
static. A batch of controllers is therefore one `Controller` whose data carry a leading
axis, and ``jax.vmap`` maps over it like over any pytree.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

InitFn = Callable[[Any, jax.Array], Any]
ActFn = Callable[[Any, Any, jax.Array, jax.Array], tuple[jax.Array, Any]]


@struct.dataclass
class Controller:
    """A controller: pytree ``data`` plus static ``init_fn``/``act_fn``.

    Attributes:
      data: pytree of the controller's own parameters (traced; batchable).
      init_fn: ``init_fn(data, key) -> ctrl_state`` (static).
      act_fn: ``act_fn(data, ctrl_state, obs, key) -> (force, ctrl_state)`` (static).
      period: sample period [s] at which ``act`` is called, or None for every
        simulation step (static). The rollout holds the force between samples.
      name: a label for reports (static).
    """

    data: Any
    init_fn: InitFn = struct.field(pytree_node=False)
    act_fn: ActFn = struct.field(pytree_node=False)
    period: float | None = struct.field(pytree_node=False, default=None)
    name: str = struct.field(pytree_node=False, default="controller")

    def init(self, key: jax.Array) -> Any:
        """``init(key) -> ctrl_state``."""
        return self.init_fn(self.data, key)

    def act(
        self, ctrl_state: Any, obs: jax.Array, key: jax.Array
    ) -> tuple[jax.Array, Any]:
        """``act(ctrl_state, obs, key) -> (force, ctrl_state)``."""
        return self.act_fn(self.data, ctrl_state, obs, key)


def _no_state(data, key):
    del data, key
    return ()


@dataclasses.dataclass(frozen=True)
class _StatelessAct:
    """``act_fn`` of a stateless controller; equal (so no retrace under jit) whenever
    it wraps the same ``act``."""

    act: Callable[[Any, jax.Array], jax.Array]

    def __call__(self, data, ctrl_state, obs, key):
        del key
        return jnp.asarray(self.act(data, obs)), ctrl_state


def make_controller(
    act: Callable[[Any, jax.Array], jax.Array],
    data: Any = (),
    *,
    period: float | None = None,
    name: str = "controller",
) -> Controller:
    """A stateless controller from ``act(data, obs) -> force``.

    Controllers built from the same ``act`` function (e.g. a module-level one) share
    their jit cache: only ``data`` differs between them.
    """
    return Controller(
        data=data,
        init_fn=_no_state,
        act_fn=_StatelessAct(act),
        period=period,
        name=name,
    )


def _constant(data, obs):
    return data + 0.0 * obs[0]


def make_constant(force=0.0) -> Controller:
    """Commands a constant force [N] (``0.0``: the passive plant)."""
    return make_controller(_constant, jnp.asarray(force, dtype=float), name="constant")


def _linear(data, obs):
    return -jnp.dot(data, obs)


def make_linear_feedback(gain) -> Controller:
    """State feedback ``u = -K obs`` with ``gain`` K of shape ``(4,)``.

    The paper's sign convention (Sec. 3.2): ``u = -K X``, ``X = [x, x_d, th, th_d]``.
    Works for a batch of gains under vmap.
    """
    gain = jnp.asarray(gain, dtype=float)
    if gain.shape[-1:] != (4,):
        raise ValueError(f"gain must have shape (4,), got {gain.shape}")
    return make_controller(_linear, gain, name="linear_feedback")
