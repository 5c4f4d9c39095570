"""n-step returns as a small piece between collection and replay.

`make_nstep(n)` gives ``(init, push)``: ``init(example) -> window`` (the last n
one-step transitions of every environment, oldest first, leaves ``(n, N, ...)``),
``push(window, transition, done) -> (window, out)`` where ``out`` is the n-step
transition starting at the oldest step (`n_step_transition`). For ``n = 1`` the
window is None and ``out`` the transition itself. The first ``n - 1`` outputs of a
run start at the window's zero padding: the trainer writes ``out`` to the replay
only from iteration ``n - 1`` on.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxpole.rl.replay import Transition


def n_step_transition(w: Transition, done, gamma) -> Transition:
    """The n-step transition starting at the oldest step of the window ``w``
    (leaves ``(n, ...)``; ``done (n, ...)`` = terminated or truncated there).

    ``reward = sum_k gamma^k r_k`` over the steps up to and including the first one
    that ended its episode (or all n); ``next_obs``/``terminated`` are those of that
    last step and ``steps`` its count, so the target bootstraps with
    ``gamma ** steps`` unless the episode terminated (truncation bootstraps).
    """
    n = w.reward.shape[0]
    not_done = 1.0 - done.astype(jnp.float32)
    alive = jnp.concatenate(
        [jnp.ones_like(not_done[:1]), jnp.cumprod(not_done, axis=0)[:-1]], axis=0
    )  # 1 while no earlier step of the window ended the episode
    disc = (gamma ** jnp.arange(n, dtype=jnp.float32)).reshape(
        (n,) + (1,) * (w.reward.ndim - 1))
    ret = jnp.sum(disc * alive * w.reward, axis=0)
    last = jnp.where(jnp.arange(n).reshape(disc.shape) == n - 1, 1.0, 1.0 - not_done)
    sel = alive * last  # one-hot over k: the step the return stops at
    count = jnp.arange(1, n + 1, dtype=jnp.float32).reshape(disc.shape)
    return Transition(
        obs=w.obs[0],
        action=w.action[0],
        reward=ret,
        next_obs=jnp.sum(sel[..., None] * w.next_obs, axis=0),
        terminated=jnp.sum(sel * w.terminated, axis=0),
        steps=jnp.sum(sel * count, axis=0),
        privileged=None if w.privileged is None else w.privileged[0],
    )


def make_nstep(n: int):
    """``(init, push)`` of the n-step window (module docstring); ``push`` takes
    the traced ``gamma`` as its last argument."""

    if n == 1:
        return (lambda example: None), (lambda w, tr, done, gamma: (None, tr))

    def init(example: Transition):
        w = jax.tree_util.tree_map(lambda x: jnp.zeros((n,) + x.shape, x.dtype),
                                   example)
        return w, jnp.zeros((n,) + example.reward.shape, bool)

    def push(window, tr: Transition, done, gamma):
        w, d = window
        shift = lambda a, x: jnp.concatenate([a[1:], x[None]], axis=0)  # noqa: E731
        w = jax.tree_util.tree_map(shift, w, tr)
        d = shift(d, done)
        return (w, d), n_step_transition(w, d, gamma)

    return init, push
