"""Cost of keep-best validation (`jaxpole.rl.validation`) beside the training it rides
on: one 500-iteration chunk of the shipped swing-up recipe (32 envs, 8 updates per
step, the balancer in the loop) against the greedy composite validation after it
(``--plants`` Table-3 plants x 20 s, default the recipe's 512), as a ratio in the same
process, and the overhead in the recipe's validated window (one validation every
``validation_every`` iterations from ``validation_from``).

    .venv/bin/python benchmarks/bench_validation.py [--plants 512] \
        [--sensing none paper_ekf] [--json out]

``--sensing`` times the validation under each `TrainConfig.validation_sensing`
(``paper_ekf``: the paper's noise through the extended Kalman filter).

Compile time is excluded (one warm-up call each); medians of ``--repeats``.
"""

from jaxpole.parallel import use_all_cpu_cores

use_all_cpu_cores()

import argparse  # noqa: E402
import os  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from common import device_report, entry, median_time, write_json  # noqa: E402

from jaxpole.rl.config import VALIDATION_SENSING  # noqa: E402
from jaxpole.rl.overlap import OverlappedChunks  # noqa: E402
from jaxpole.rl.pair import pair_configs  # noqa: E402
from jaxpole.rl.policy import SHIPPED  # noqa: E402
from jaxpole.rl.train import Best, make_train  # noqa: E402
from jaxpole.rl.validation import make_validation  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--plants", type=int, default=None)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sensing", nargs="+", default=None, choices=VALIDATION_SENSING,
                    help="validation sensing(s) to time (default: the recipe's)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    recipe = pair_configs("full")["swingup"]
    a.plants = a.plants or recipe.validation_plants
    a.sensing = a.sensing or [recipe.validation_sensing]
    cfg = recipe.replace(
        handover=os.path.join(SHIPPED, "balance"), validation_plants=a.plants
    )
    trainer = make_train(cfg.replace(validation_plants=0))
    chunk = jax.jit(trainer.chunk)
    state = {"ts": jax.jit(trainer.init)(jax.random.key(0))}
    for _ in range(2):  # compile, then fill the buffer past warm-up
        state["ts"] = jax.block_until_ready(chunk(state["ts"])[0])

    def one_chunk():
        state["ts"] = jax.block_until_ready(chunk(state["ts"])[0])

    chunk_s = median_time(one_chunk, a.repeats)
    actor = state["ts"].agent.actor
    print(device_report())
    print(f"training chunk ({cfg.chunk_iterations} iterations x {cfg.num_envs} envs, "
          f"{cfg.updates_per_step} updates/step): {chunk_s:.2f} s")
    every = recipe.validation_every or recipe.chunk_iterations
    window_s = chunk_s * every / cfg.chunk_iterations
    n_val = (recipe.iterations - recipe.validation_from) // every
    rows = []
    for sensing in a.sensing:
        score = jax.jit(make_validation(cfg.replace(validation_sensing=sensing)))
        jax.block_until_ready(score(actor))
        val_s = median_time(lambda s=score: jax.block_until_ready(s(actor)), a.repeats)
        print(f"validation ({a.plants} plants x 20 s, composite, sensing {sensing}): "
              f"{val_s:.3f} s; overhead {val_s / chunk_s:.1%} of a chunk")
        print(f"  recipe: one validation every {every} iterations ({window_s:.2f} s of "
              f"training): overhead {val_s / window_s:.0%} there; {n_val} validations, "
              f"{n_val * val_s:.0f} s per run")
        rows += [
            entry(f"validation_{sensing}_{a.plants}_plants_per_chunk", val_s, "s",
                  "one training chunk", chunk_s),
            entry(f"validation_{sensing}_{a.plants}_plants_per_{every}_iterations",
                  val_s, "s", f"{every} training iterations", window_s),
        ]
        if len(jax.devices()) > 1:
            rows.append(overlapped_window(cfg.replace(validation_sensing=sensing),
                                          state["ts"], chunk_s, a.repeats))
    write_json(a.json, rows)


def overlapped_window(cfg, ts, chunk_s, repeats):
    """One chunk with a validation after every ``validation_every`` iterations, run
    inside the chunk (the training waits) and by `OverlappedChunks` (on the second
    device while the training goes on), against the same chunk without validation."""
    trainer = make_train(cfg.replace(validation_from=0))
    inside = jax.jit(trainer.chunk)
    runner = OverlappedChunks(trainer, jax.devices()[1])
    ts = ts.replace(best=Best(actor=ts.agent.actor, score=jnp.float32(-1.0),
                              iteration=jnp.int32(0)))

    def overlapped():
        return jax.block_until_ready(runner.collect(runner.dispatch(ts, 0), ts.best))

    jax.block_until_ready(inside(ts))
    overlapped()  # compile both
    inside_s = median_time(lambda: jax.block_until_ready(inside(ts)), repeats)
    over_s = median_time(overlapped, repeats)
    n = cfg.chunk_iterations // trainer.every
    print(f"  a chunk with {n} validations ({cfg.validation_sensing}): "
          f"{inside_s:.2f} s validated inside the chunk, {over_s:.2f} s on the second "
          f"device while training (OverlappedChunks), {chunk_s:.2f} s without")
    return entry(f"chunk_validated_on_second_device_{cfg.validation_sensing}", over_s,
                 "s", "the same chunk validated inside it", inside_s)


if __name__ == "__main__":
    main()
