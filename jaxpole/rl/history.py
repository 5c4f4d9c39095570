"""Observation histories of the exported policies: frames, newest first.

A *frame* is the observation features ``[x, x_dot, sin th, cos th, th_dot]``
(`jaxpole.env.features`, 5 numbers); a history of ``k`` frames is their concatenation,
shape ``(..., 5 k)``, newest first, and a fresh one is its first frame repeated ``k``
times: the layout of `jaxpole.env.ObservationHistory`, so an exported actor sees in
closed loop (`jaxpole.rl.policy`) what it saw in training.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxpole.env import OBS_SIZE


def push(hist, frame, fresh, k: int):
    """Shift ``frame (..., 5)`` into ``hist (..., 5 k)`` (newest first); where
    ``fresh`` (bool, broadcast over the leading axes) the result is ``frame``
    repeated ``k`` times."""
    if k == 1:
        return frame
    shifted = jnp.concatenate([frame, hist[..., :-OBS_SIZE]], axis=-1)
    reps = (1,) * (frame.ndim - 1) + (k,)
    fresh = jnp.asarray(fresh)[..., None] if jnp.ndim(fresh) else fresh
    return jnp.where(fresh, jnp.tile(frame, reps), shifted)


def view(hist, k_src: int, k_dst: int):
    """The newest ``k_dst`` frames of ``hist (..., 5 k_src)``: how one shared history
    serves two policies (the composite)."""
    if k_dst > k_src:
        raise ValueError(
            f"a policy reading {k_dst} frames cannot run on a history of {k_src}")
    return hist[..., : k_dst * OBS_SIZE]
