"""Checkpointing beside training: the recipe's swing-up chunks with a checkpoint after
each, written in the background (`jaxpole.rl.checkpoint.Checkpointer`, what
`run_training` does)
against the same loop with the synchronous `save_checkpoint`, in the same process.

    .venv/bin/python benchmarks/bench_checkpoint.py [--chunks 2] [--rounds 3] \
        [--json out]

The state is the shipped swing-up recipe's (32 envs, 8 updates per step, the balancer
in the loop) after two chunks; its replay buffer is then filled to its
1e6 capacity with those collected transitions repeated, as late in a run (the write
cost grows with the filled part). Compile time is excluded (one warm-up chunk).
"""

import argparse
import os
import statistics
import tempfile
import time

import jax
import jax.numpy as jnp
from common import device_report, entry, median_time, write_json

from jaxpole.rl.checkpoint import Checkpointer, save_checkpoint
from jaxpole.rl.envs import load_balancer
from jaxpole.rl.policy import SHIPPED
from jaxpole.rl.recipes import pair_configs
from jaxpole.rl.train import make_train


def full_buffer(ts):
    """``ts`` with every buffer slot holding one of the transitions collected so far."""
    buf = ts.buffer
    idx = jnp.arange(buf.capacity) % int(buf.size)
    filled = jax.tree_util.tree_map(lambda x: x[idx], buf.data)
    return ts.replace(buffer=buf.replace(
        data=filled, size=jnp.asarray(buf.capacity, buf.size.dtype)))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--chunks", type=int, default=2, help="chunks per round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    cfg = pair_configs()["swingup"]
    record = {"config": cfg.to_dict(), "seeds": [0]}
    trainer = make_train(cfg, balancer=load_balancer(os.path.join(SHIPPED, "balance")))
    chunk = jax.jit(trainer.chunk)
    ts = jax.jit(trainer.init)(jax.random.key(0))
    for _ in range(2):  # compile, then collect past warm-up
        ts = jax.block_until_ready(chunk(ts)[0])
    ts = jax.block_until_ready(full_buffer(ts))
    print(device_report())

    def chunks_then(save):
        state = ts
        start = time.perf_counter()
        for _ in range(a.chunks):
            state = jax.block_until_ready(chunk(state)[0])
            save(state)
        return time.perf_counter() - start

    times = {"none": [], "sync": [], "background": []}
    with tempfile.TemporaryDirectory() as d:
        fresh = iter(range(10**6))  # a new directory per save: orbax skips a step
        alone = median_time(  # that a directory already holds
            lambda: save_checkpoint(os.path.join(d, f"alone{next(fresh)}"), ts, record),
            3,
        )
        for r in range(a.rounds):  # interleaved, so that drifts hit every mode alike
            times["none"].append(chunks_then(lambda s: None))
            times["sync"].append(chunks_then(
                lambda s, r=r: save_checkpoint(os.path.join(d, f"sync{r}"), s, record)))
            start = time.perf_counter()
            with Checkpointer(os.path.join(d, f"background{r}")) as ckpt:
                chunks_then(lambda s: ckpt.save(s, record))
            times["background"].append(time.perf_counter() - start)
    bare, sync, background = (statistics.median(times[k]) / a.chunks
                              for k in ("none", "sync", "background"))
    print(f"one save of the state, alone: {alone:.2f} s")
    print(f"per chunk of {cfg.chunk_iterations} iterations (median of {a.rounds} "
          f"rounds of {a.chunks}): {bare:.2f} s without checkpoints, {sync:.2f} s "
          f"saving synchronously, {background:.2f} s saving in the background")
    write_json(a.json, [
        entry("checkpointed_chunk_background_s", background, "s",
              "the same chunk with synchronous save_checkpoint", sync),
        entry("checkpoint_save_alone_s", alone, "s",
              f"one training chunk ({cfg.chunk_iterations} iterations)", bare),
    ])


if __name__ == "__main__":
    main()
