"""Observation histories: frames, newest first.

A history of ``k`` frames (each an observation of ``n`` numbers, e.g. the five
features ``[x, x_dot, sin th, cos th, th_dot]`` of `jaxpole.env.features`) is their
concatenation, shape ``(..., n k)``, newest first; a fresh one is its first frame
repeated ``k`` times. `jaxpole.env.ObservationHistory` keeps one in training and
`jaxpole.rl.policy` in closed loop, so an exported actor sees what it saw in training.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxpole.env.core import OBS_SIZE


def fresh(frame, k: int):
    """The history of ``k`` copies of ``frame (..., n)``: shape ``(..., n k)``."""
    return jnp.tile(frame, (1,) * (jnp.ndim(frame) - 1) + (k,))


def push(hist, frame, is_fresh, k: int):
    """Shift ``frame (..., n)`` into ``hist (..., n k)`` (newest first); where
    ``is_fresh`` (bool, broadcast over the leading axes) the result is `fresh`."""
    if k == 1:
        return frame
    shifted = jnp.concatenate([frame, hist[..., : -frame.shape[-1]]], axis=-1)
    is_fresh = jnp.asarray(is_fresh)[..., None] if jnp.ndim(is_fresh) else is_fresh
    return jnp.where(is_fresh, fresh(frame, k), shifted)


def view(hist, k_src: int, k_dst: int, frame_size: int = OBS_SIZE):
    """The newest ``k_dst`` frames of ``hist (..., frame_size k_src)``: how one shared
    history serves two policies (the composite).

    Raises:
      ValueError: ``k_dst > k_src``.
    """
    if k_dst > k_src:
        raise ValueError(
            f"a policy reading {k_dst} frames cannot run on a history of {k_src}")
    return hist[..., : k_dst * frame_size]
