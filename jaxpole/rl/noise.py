"""Exploration noise of Eq. (39), decaying as in Table 2.

Scale ``epsilon(k) = max(0.01, (1 - 0.005)^k)`` (Table 2), ``k`` the decay ticks, one
tick every `DECAY_EVERY` (500) environment steps summed over the parallel environments
(one 10 s episode). Processes (`Exploration`, for N environments):

* `ou_noise`: ``n_{t+1} = n_t - 0.15 n_t + sigma N(0, 1)``, reset to 0 with the episode;
* `gaussian_noise`: ``sigma N(0, 1)``, independent per step.

The action is ``clip(mu(s) + epsilon scale_i n, -1, 1)`` in normalised units (x the
force limit), ``scale_i`` 1 or, with ``per_env``, a fixed log-spaced ladder from 1 to
0.1 over the environments (`env_scales`, Ape-X style)."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

EPS_START, EPS_END, EPS_DECAY = 1.0, 0.01, 0.005  # Table 2
DECAY_EVERY = 500  # environment steps (all environments) per decay tick
OU_THETA = 0.15


def epsilon(tick, eps_start=EPS_START, eps_end=EPS_END, decay=EPS_DECAY):
    """Table 2's decaying scale at decay tick ``tick`` (traced)."""
    return jnp.maximum(eps_end, eps_start * (1.0 - decay) ** tick)


def env_scales(num_envs: int, per_env: bool, low: float = 0.1) -> jax.Array:
    """``(N,)`` fixed per-environment noise multipliers."""
    if not per_env or num_envs == 1:
        return jnp.ones((num_envs,), jnp.float32)
    return jnp.asarray(np.geomspace(1.0, low, num_envs), jnp.float32)


class Exploration(NamedTuple):
    """``init() -> state``; ``sample(key, state, sigma) -> (noise (N,), state)``;
    ``reset(state, done (N,)) -> state`` at episode ends."""

    init: Callable
    sample: Callable
    reset: Callable


def ou_noise(num_envs: int, theta: float = OU_THETA) -> Exploration:
    def sample(key, state, sigma):
        new = state - theta * state + sigma * jax.random.normal(key, state.shape)
        return new, new

    return Exploration(
        init=lambda: jnp.zeros((num_envs,), jnp.float32),
        sample=sample,
        reset=lambda state, done: jnp.where(done, 0.0, state),
    )


def gaussian_noise(num_envs: int) -> Exploration:
    def sample(key, state, sigma):
        return sigma * jax.random.normal(key, state.shape), state

    return Exploration(
        init=lambda: jnp.zeros((num_envs,), jnp.float32),
        sample=sample,
        reset=lambda state, done: state,
    )


NOISES = {"ou": ou_noise, "gaussian": gaussian_noise}
