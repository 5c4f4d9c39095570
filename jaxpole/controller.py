"""The controller contract and the sample-period rule.

A controller is a pair of pure functions:

    init(key) -> ctrl_state
    act(ctrl_state, obs, key) -> (force, ctrl_state)

``obs`` is the *measured* state ``[x, x_dot, theta, theta_dot]`` (noisy, quantised as
the sensors give it) and ``force`` [N] is what the controller commands, feed-forward
included; the rollout applies the force bound.

`Controller` packages the pair as a pytree: its ``data`` (gains, an identified model,
network weights) are leaves, while the two functions and the sample ``period`` are
static. A batch of controllers is therefore one `Controller` whose data carry a leading
axis, and ``jax.vmap`` maps over it like over any pytree.

This module sits below `jaxpole.simulate` and every controller: it imports nothing from
jaxpole.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

# [rad] Remark 4 / Sec. 4.2.2: the balancing controller acts at abs(wrap(theta)) below
# it (the model-based switch and the DDPG pair's hand-over), and the balancing task
# starts inside it
SWITCH_ANGLE = 0.17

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


def decimation(period: float | None, dt: float) -> int:
    """Simulation steps per controller sample: ``period / dt`` as a whole number.

    Args:
      period: the controller's sample period [s], or None (act every step: 1).
      dt: the step [s] it is held over; must be a concrete Python number.

    Raises:
      ValueError: ``dt`` is traced, or ``period`` is not a whole multiple (>= 1) of
        ``dt`` (relative tolerance 1e-6).
    """
    if period is None:
        return 1
    try:
        ratio = float(period) / float(dt)
    except (TypeError, jax.errors.ConcretizationTypeError) as err:
        raise ValueError(
            "a controller with a sample period needs a concrete (Python float) dt"
        ) from err
    n = int(round(ratio))
    if n < 1 or not math.isclose(ratio, n, rel_tol=1e-6):
        raise ValueError(
            f"controller period {period} s is not a whole multiple of dt = {dt} s"
        )
    return n
