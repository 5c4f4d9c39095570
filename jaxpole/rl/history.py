"""Observation histories: the policy's input as frames, newest first.

A *frame* is the observation features ``[x, x_dot, sin th, cos th, th_dot]``
(`jaxpole.env.features`, 5 numbers) and, with ``actions=True``, the normalised force
in [-1, 1] commanded (and held) during the step leading to that observation (6 numbers;
`TrainConfig.action_history`). A history of ``k`` frames is their concatenation,
shape ``(..., k w)``, newest first; a fresh one is its first frame repeated ``k``
times, with action 0. The trainer (`jaxpole.rl.train`) and the exported controllers
(`jaxpole.rl.policy`) build it the same way, so an exported actor sees in closed loop
what it saw in training.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxpole.env import OBS_SIZE as OBS_FEATURES  # [x, x_dot, sin, cos, th_dot]

ACTION_SCALE = 1.0  # the action entry is already in [-1, 1]


def frame_width(actions: bool) -> int:
    """Numbers per frame: 5, or 6 with the applied action."""
    return OBS_FEATURES + int(bool(actions))


def make_frame(feats, applied, actions: bool):
    """Frame ``(..., w)`` from features ``(..., 5)`` and the applied normalised
    action ``(...)`` (ignored without ``actions``)."""
    if not actions:
        return feats
    applied = jnp.broadcast_to(jnp.asarray(applied, feats.dtype), feats.shape[:-1])
    return jnp.concatenate([feats, applied[..., None]], axis=-1)


def history_scale(obs_scale, history: int, actions: bool) -> tuple:
    """Input scale of a network reading ``history`` frames (`jaxpole.rl.networks`):
    ``obs_scale`` for the features, 1 for the action entry."""
    frame = tuple(float(s) for s in obs_scale)
    if actions:
        frame = frame + (ACTION_SCALE,)
    return frame * int(history)


def push(hist, frame, fresh, k: int):
    """Shift ``frame (..., w)`` into ``hist (..., k w)`` (newest first); where
    ``fresh`` (bool, broadcast over the leading axes) the result is ``frame``
    repeated ``k`` times."""
    if k == 1:
        return frame
    w = frame.shape[-1]
    shifted = jnp.concatenate([frame, hist[..., : -w]], axis=-1)
    reps = (1,) * (frame.ndim - 1) + (k,)
    fresh = jnp.asarray(fresh)[..., None] if jnp.ndim(fresh) else fresh
    return jnp.where(fresh, jnp.tile(frame, reps), shifted)


def view(hist, k_src: int, actions_src: bool, k_dst: int, actions_dst: bool):
    """The newest ``k_dst`` frames of ``hist (..., k_src w_src)`` in the layout of a
    policy reading ``k_dst`` frames with (``actions_dst``) or without the action
    entry: how one shared history serves two policies (the composite, the frozen
    balancer in training)."""
    if k_dst > k_src:
        raise ValueError(
            f"a policy reading {k_dst} frames cannot run on a history of {k_src}"
        )
    if actions_dst and not actions_src:
        raise ValueError(
            "a policy reading applied actions cannot run on a history without them"
        )
    w_src, w_dst = frame_width(actions_src), frame_width(actions_dst)
    if w_src == w_dst:
        return hist[..., : k_dst * w_dst]
    lead = hist.shape[:-1]
    frames = hist.reshape(lead + (k_src, w_src))[..., :k_dst, :w_dst]
    return frames.reshape(lead + (k_dst * w_dst,))
