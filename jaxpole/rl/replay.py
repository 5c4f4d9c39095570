"""A jittable ring-buffer replay memory (Sec. 4.1: experience replay D).

``buffer = init(example_transition)``; ``buffer = add(buffer, batch_of_transitions)``
writes N transitions at the write pointer, wrapping around at ``capacity`` (the oldest
are overwritten); ``add(buffer, batch, valid)`` with a traced bool ``valid`` writes
them only where it is true and leaves the buffer unchanged otherwise, without a
``lax.cond`` (under ``vmap`` over seeds a cond on a batched flag becomes a select of
two whole buffers per step); ``sample(buffer, key, batch_size)`` draws uniformly
with replacement from the filled part. Capacity and batch size are static;
everything else is a value.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct


class Transition(NamedTuple):
    """One transition (add a leading axis for a batch).

    obs (F,), action () normalised in [-1, 1], reward (), next_obs (F,),
    terminated () float (1 = no bootstrapping from next_obs), steps () float or None:
    for an n-step transition (``TrainConfig.n_step > 1``) ``reward`` is the discounted
    sum of ``steps`` rewards and ``next_obs`` the observation ``steps`` steps later,
    so the target bootstraps with ``gamma ** steps``; ``None`` means one step.
    privileged (P,) or None: the plant's features (``info["plant_features"]`` of the
    environment), seen by an asymmetric critic only (``privileged_critic``); an
    episode keeps its plant, so they hold for ``next_obs`` too.
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    steps: Any = None
    privileged: Any = None


@struct.dataclass
class ReplayBuffer:
    data: Any  # Transition with leading axis `capacity`
    ptr: jax.Array  # int32 next write index
    size: jax.Array  # int32 number of valid entries (<= capacity)

    @property
    def capacity(self) -> int:
        return jax.tree_util.tree_leaves(self.data)[0].shape[0]


def make_replay(capacity: int):
    """``(init, add, sample)`` for a ring buffer of static ``capacity``."""
    if not isinstance(capacity, int) or capacity < 1:
        raise ValueError(f"capacity must be an int >= 1, got {capacity!r}")

    def init(example: Transition) -> ReplayBuffer:
        data = jax.tree_util.tree_map(
            lambda x: jnp.zeros((capacity,) + jnp.shape(x), jnp.result_type(x)), example
        )
        return ReplayBuffer(
            data=data, ptr=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32)
        )

    def add(buf: ReplayBuffer, batch: Transition, valid=True) -> ReplayBuffer:
        n = jax.tree_util.tree_leaves(batch)[0].shape[0]
        if n > capacity:
            raise ValueError(f"cannot add {n} transitions to a buffer of {capacity}")
        idx = (buf.ptr + jnp.arange(n, dtype=jnp.int32)) % capacity
        valid = jnp.asarray(valid, bool)
        data = jax.tree_util.tree_map(
            lambda d, b: d.at[idx].set(jnp.where(valid, b, d[idx])), buf.data, batch)
        step = jnp.where(valid, n, 0).astype(jnp.int32)
        return ReplayBuffer(
            data=data,
            ptr=(buf.ptr + step) % capacity,
            size=jnp.minimum(buf.size + step, capacity),
        )

    def sample(buf: ReplayBuffer, key: jax.Array, batch_size: int) -> Transition:
        idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buf.size, 1))
        return jax.tree_util.tree_map(lambda d: d[idx], buf.data)

    return init, add, sample


def mirror_half(key: jax.Array, batch: Transition, mirror_obs) -> Transition:
    """Symmetry augmentation of a batch: each transition of ``batch`` (leading
    axis B) is replaced, with probability 1/2, by its mirror image: ``mirror_obs``
    of ``obs`` and ``next_obs``, ``-action``, the rest (reward, termination, steps,
    the plant's features) unchanged. For a plant symmetric under ``mirror_obs``
    (`jaxpole.env.mirror_features`) the mirrored transitions are as real as the
    drawn ones: the buffer holds twice the data, at the same batch size and cost."""
    flip = jax.random.bernoulli(key, 0.5, jnp.shape(batch.action))

    def obs(o):
        return jnp.where(flip[..., None], mirror_obs(o), o)

    return batch._replace(obs=obs(batch.obs), next_obs=obs(batch.next_obs),
                          action=jnp.where(flip, -batch.action, batch.action))
