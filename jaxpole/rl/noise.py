"""Exploration noise of Eq. (39), decaying as in Table 2.

Scale: ``epsilon(k) = max(eps_end, eps_start (1 - decay)^k)`` with Table 2's
``eps_start = 1``, ``eps_end = 0.01``, ``decay = 0.005``, where ``k`` counts decay
ticks;
one tick is ``decay_every`` environment steps summed over all parallel environments
(default 500 = one 10 s episode, i.e. the paper's per-episode decay).

Process (the paper names Ornstein-Uhlenbeck as an example and is silent on its
constants): per environment,

* ``"ou"``: ``n_{t+1} = n_t - theta n_t + sigma N(0, 1)`` with ``theta = 0.15``, and
  the action noise is ``epsilon * scale_i * n_t`` (stationary std of ``n`` is
  ``sigma / sqrt(2 theta - theta^2)``); it is reset to 0 with the episode.
* ``"gaussian"``: ``epsilon * scale_i * sigma * N(0, 1)``, independent per step.

``scale_i`` is 1 for every environment, or with ``per_env=True`` a fixed log-spaced
ladder from 1 down to ``0.1`` over the N environments (Ape-X style: some environments
always explore little, so good behaviour keeps being seen). The action is
``clip(mu(s) + noise, -1, 1)`` in normalised units (times 6 N).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def epsilon(tick, eps_start, eps_end, decay):
    """Table 2's decaying scale at decay tick ``tick`` (traced)."""
    return jnp.maximum(eps_end, eps_start * (1.0 - decay) ** tick)


def env_scales(num_envs: int, per_env: bool, low: float = 0.1) -> jax.Array:
    """``(N,)`` fixed per-environment noise multipliers."""
    if not per_env or num_envs == 1:
        return jnp.ones((num_envs,), jnp.float32)
    return jnp.asarray(np.geomspace(1.0, low, num_envs), jnp.float32)


def next_noise(kind: str, key, state, sigma, ou_theta):
    """One step of the noise process; ``state`` (N,) is the OU state (unused for
    Gaussian). Returns ``(unit_noise (N,), new_state (N,))``."""
    z = jax.random.normal(key, state.shape, state.dtype)
    if kind == "ou":
        new = state - ou_theta * state + sigma * z
        return new, new
    if kind == "gaussian":
        return sigma * z, state
    raise ValueError(f"noise kind must be 'ou' or 'gaussian', got {kind!r}")
