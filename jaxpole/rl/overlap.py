"""Keep-best validation on a second device while training goes on, for one seed.

Inside `jaxpole.rl.train`'s ``chunk`` the greedy validation (`jaxpole.rl.validation`)
stops the training every ``validation_every`` iterations: a rollout of hundreds of
plants is elementwise work that XLA's CPU backend runs on one thread, while the other
core waits. Nothing in the training depends on the score, only the kept actor does.
So `OverlappedChunks` runs the same iterations (``trainer.advance``) on the first
device and each due validation (``trainer.validate``) on a copy of the actor on the
second, and keeps the best actor on the host by the rule of ``chunk`` (a tie goes
to the later actor; before ``validation_from`` nothing is scored).

The training itself is the same computation as ``chunk``'s; that the kept actor,
its score and iteration and the whole training state come out equal is tested
(``tests/test_rl_overlap.py``, small networks, no noise). The validation is
compiled as its own program here and fused into the chunk's there, and a 20 s
rollout under noise behind the filter amplifies the rounding differences: for the
shipped recipe's seed 3 (paper noise + EKF, 512 plants) the same actor of
iteration 13200 scored 0.967 here and 0.961 inside ``chunk``. The trained states
stay bit-identical; the scores, and so the pick, are those of the program that
ran. `jaxpole.rl.cli.run_training` uses this class for every single-seed run
that validates (on the second device when the host has two,
`jaxpole.parallel.use_all_cpu_cores`, or on the run's own ``device``), so a run
scores its actors alike wherever it runs.

``device`` may also be the training's own device: each validation then runs after
the part of the chunk it scores, on the same core.

    runner = OverlappedChunks(trainer, jax.devices()[1])
    handle = runner.dispatch(ts, first_iteration)   # returns at once
    ts, metrics = runner.collect(handle, best)       # waits; best = ts.best before
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxpole.rl.train import Best, Trainer


@dataclasses.dataclass
class _Handle:
    state: Any  # the TrainState after the chunk (its ``best`` not yet updated)
    parts: list  # per part: (iteration, metrics, [(name, actor, score future)])


class OverlappedChunks:
    """``trainer.chunk`` for one seed, with its validations run on ``device``."""

    def __init__(self, trainer: Trainer, device):
        if trainer.validate is None:
            raise ValueError("OverlappedChunks: the configuration does not validate "
                             "(validation_plants = 0); use trainer.chunk")
        self.config = trainer.config
        self.every = trainer.every
        self.device = device
        self._advance = jax.jit(trainer.advance)
        self._score = jax.jit(trainer.validate)

    def dispatch(self, ts, first_iteration: int) -> _Handle:
        """Start one chunk from ``ts`` (at ``first_iteration``, known on the host so
        that nothing here waits for the devices)."""
        cfg, parts = self.config, []
        for j in range(cfg.chunk_iterations // self.every):
            ts, m = self._advance(ts)
            it = first_iteration + (j + 1) * self.every
            scored = []
            if it >= cfg.validation_from:
                candidates = [("validation_success", ts.agent.actor)]
                if ts.average is not None:
                    candidates.append(("validation_average", ts.average))
                for name, actor in candidates:
                    away = jax.device_put(actor, self.device)
                    scored.append((name, actor, self._score(away)))
            parts.append((it, m, scored))
        return _Handle(state=ts, parts=parts)

    def collect(self, handle: _Handle, best: Best):
        """``(ts, metrics)`` as ``trainer.chunk`` returns them, ``ts.best`` the best
        of ``best`` and this chunk's candidates."""
        metrics = []
        for it, m, scored in handle.parts:
            length = m["episodes"].shape[0]
            shown = {}
            for name, actor, score in scored:
                value = np.float32(jax.device_get(score))
                shown[name] = value
                if value >= np.float32(jax.device_get(best.score)):
                    best = Best(
                        actor=actor,
                        score=jnp.asarray(value, jnp.float32),
                        iteration=jnp.asarray(it, jnp.int32),
                    )
            names = ["validation_success"]
            if handle.state.average is not None:
                names.append("validation_average")
            metrics.append(dict(m, **{
                n: jnp.full((length,), shown.get(n, np.nan), jnp.float32)
                for n in names
            }))
        merged = jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *metrics)
        return handle.state.replace(best=best), merged
