"""The simplest controllers: a constant force and linear state feedback.

Both are stateless controllers built with `jaxpole.controller.make_controller`; the
contract itself (`jaxpole.controller.Controller`) lives below `jaxpole.simulate`.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxpole.controller import Controller, make_controller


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
