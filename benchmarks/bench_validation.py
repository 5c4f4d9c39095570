"""Cost of the optional greedy validation (`jaxpole.rl.validation`, what
``run_training(validation=...)`` does after every chunk) beside the training it
rides on: one 500-iteration chunk of the recipe's swing-up agent (32 envs, 8 updates
per step, the shipped balancer in the loop) against one validation of the composite
on ``--plants`` Table-3 plants x 20 s, per sensing, as a ratio in the same process.

    .venv/bin/python benchmarks/bench_validation.py [--plants 256] \
        [--sensing none lab paper_ekf] [--json out]

Compile time is excluded (one warm-up call each); medians of ``--repeats``.
"""

import argparse
import os

import jax
from common import device_report, entry, median_time, write_json

from jaxpole.rl.envs import load_balancer
from jaxpole.rl.policy import SHIPPED
from jaxpole.rl.recipes import pair_configs
from jaxpole.rl.train import make_train
from jaxpole.rl.validation import VALIDATION_SENSING, make_validation


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--plants", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sensing", nargs="+", default=["lab"],
                    choices=VALIDATION_SENSING)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    cfg = pair_configs()["swingup"]
    balancer = load_balancer(os.path.join(SHIPPED, "balance"))
    tr = make_train(cfg, balancer=balancer)
    chunk = jax.jit(tr.chunk)
    ts = jax.block_until_ready(chunk(jax.jit(tr.init)(jax.random.key(0)))[0])
    print(device_report())
    t_chunk = median_time(lambda: jax.block_until_ready(chunk(ts)), a.repeats)
    print(f"one chunk of {cfg.chunk_iterations} iterations: {t_chunk:.2f} s")
    entries = []
    for sensing in a.sensing:
        score = jax.jit(make_validation(cfg, a.plants, sensing, balancer=balancer))
        jax.block_until_ready(score(ts.agent.actor))
        t = median_time(lambda s=score: jax.block_until_ready(s(ts.agent.actor)),
                        a.repeats)
        print(f"validation on {a.plants} plants ({sensing}): {t:.2f} s "
              f"({t / t_chunk:.2f} of a chunk)")
        entries.append(entry(f"validation_{sensing}_{a.plants}_s", t, "s",
                             f"one training chunk ({cfg.chunk_iterations} it)",
                             t_chunk))
    write_json(a.json, entries)


if __name__ == "__main__":
    main()
