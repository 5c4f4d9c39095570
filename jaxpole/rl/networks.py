"""Actor and critic networks of Sec. 4.2.3 (flax linen).

Both have two hidden layers of 128 and 200 ReLU units. The critic takes the observation
at its first layer and concatenates the action at its second (Lillicrap et al.); the
actor ends in ``tanh`` so its output is a *normalised* force in [-1, 1], scaled to the
force bound (6 N) by the caller (`jaxpole.rl.policy`, `jaxpole.rl.train`).

Inputs are multiplied by a fixed ``obs_scale`` (default ``[5, 1, 1, 1, 0.1]``, i.e.
x / 0.2 m, theta_dot / 10 rad/s) so every feature is O(1); the paper is silent on input
normalisation. ``layer_norm=True`` (a stabiliser, off in the paper's configuration)
inserts LayerNorm before each hidden ReLU.
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax.numpy as jnp

DEFAULT_OBS_SCALE = (5.0, 1.0, 1.0, 1.0, 0.1)


def actor_force(action, force_limit):
    """Force [N] commanded for a normalised action ``a`` in [-1, 1]:
    ``clip(force_limit a, -force_limit, force_limit)``."""
    return jnp.clip(force_limit * action, -force_limit, force_limit)


class Actor(nn.Module):
    """``obs (..., 5) -> action (...,)`` in [-1, 1] (tanh)."""

    hidden: Sequence[int] = (128, 200)
    obs_scale: Sequence[float] = DEFAULT_OBS_SCALE
    layer_norm: bool = False

    @nn.compact
    def __call__(self, obs):
        h = obs * jnp.asarray(self.obs_scale, obs.dtype)
        for width in self.hidden:
            h = nn.Dense(width)(h)
            if self.layer_norm:
                h = nn.LayerNorm()(h)
            h = nn.relu(h)
        out = nn.Dense(1, kernel_init=nn.initializers.uniform(3e-3))(h)
        return jnp.tanh(out[..., 0])


class Critic(nn.Module):
    """``(obs (..., 5), action (...,)) -> Q (...,)``; the action joins at layer 2."""

    hidden: Sequence[int] = (128, 200)
    obs_scale: Sequence[float] = DEFAULT_OBS_SCALE
    layer_norm: bool = False

    @nn.compact
    def __call__(self, obs, action):
        h = obs * jnp.asarray(self.obs_scale, obs.dtype)
        h = nn.Dense(self.hidden[0])(h)
        if self.layer_norm:
            h = nn.LayerNorm()(h)
        h = nn.relu(h)
        h = jnp.concatenate([h, action[..., None]], axis=-1)
        for width in self.hidden[1:]:
            h = nn.Dense(width)(h)
            if self.layer_norm:
                h = nn.LayerNorm()(h)
            h = nn.relu(h)
        return nn.Dense(1)(h)[..., 0]
