"""Throughput of DDPG training: env steps/s and gradient updates/s vs the number of
parallel environments, 8 seeds in one vmapped call vs 8 runs one after another, the
cost of training on the extended Kalman filter's estimate (``noise_space="ekf"``:
two filter updates per environment step) against plain observation noise, and
`jaxpole.rl.train_pair`'s two swing-up candidates trained side by side (one per
device) against one after another (``--candidate-iters``, 0 to skip).

    .venv/bin/python benchmarks/bench_train.py [--envs 1 16 256 1024 4096] \
        [--filter-envs 32 1024] [--candidate-iters 100] [--json out]

Compile time is measured apart from steady state (block_until_ready; median of
``--repeats``). The baseline of the scaling table is ``num_envs=1``; the baseline of the
seed comparison is the sequential runs, in the same process.
"""

from jaxpole.parallel import use_all_cpu_cores

use_all_cpu_cores()

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from common import entry, write_json  # noqa: E402

from jaxpole.rl.config import TrainConfig  # noqa: E402
from jaxpole.rl.train import make_train  # noqa: E402


def _time(fn, arg, repeats):
    t = time.perf_counter()
    out = jax.block_until_ready(fn(arg))
    compile_s = time.perf_counter() - t
    times = []
    state = out[0] if isinstance(out, tuple) else out
    for _ in range(repeats):
        t = time.perf_counter()
        res = jax.block_until_ready(fn(state))
        times.append(time.perf_counter() - t)
        state = res[0]
    return compile_s, statistics.median(times)


def bench_envs(n, iters, ups, repeats, noise_space="observation"):
    cfg = TrainConfig(
        noise_space=noise_space,
        num_envs=n,
        iterations=iters,
        chunk_iterations=iters,
        updates_per_step=ups,
        warmup_steps=0,
        buffer_size=max(100_000, 4 * n),
    )
    tr = make_train(cfg)
    ts = jax.jit(tr.init)(jax.random.key(0))
    chunk = jax.jit(tr.chunk)
    t = time.perf_counter()
    ts, _ = jax.block_until_ready(chunk(ts))
    compile_s = time.perf_counter() - t
    while int(ts.buffer.size) < cfg.batch_size:  # fill so that every step updates
        ts, _ = chunk(ts)
    times = []
    for _ in range(repeats):
        u0 = int(ts.updates)
        t = time.perf_counter()
        ts, _ = jax.block_until_ready(chunk(ts))
        times.append(time.perf_counter() - t)
        assert int(ts.updates) - u0 == ups * iters
    t = statistics.median(times)
    return dict(
        compile_s=compile_s,
        chunk_s=t,
        env_steps_per_s=n * iters / t,
        updates_per_s=ups * iters / t,
    )


def bench_seeds(n_seeds, repeats):
    cfg = TrainConfig(
        num_envs=64,
        iterations=100,
        chunk_iterations=100,
        updates_per_step=1,
        warmup_steps=0,
        buffer_size=20_000,
    )
    tr = make_train(cfg)
    keys = jnp.stack([jax.random.key(i) for i in range(n_seeds)])
    ts_b = jax.jit(jax.vmap(tr.init))(keys)  # 64 envs x 100 steps fill the batch
    chunk_b = jax.jit(jax.vmap(tr.chunk))
    cb, tb = _time(chunk_b, ts_b, repeats)
    chunk = jax.jit(tr.chunk)
    ts1 = jax.jit(tr.init)(keys[0])
    cs, t1 = _time(chunk, ts1, repeats)
    return dict(
        vmapped_s=tb,
        sequential_s=n_seeds * t1,
        speedup=n_seeds * t1 / tb,
        compile_vmapped_s=cb,
        compile_single_s=cs,
    )


def bench_candidates(iters, repeats):
    """The recipe's swing-up candidates (`swingup_candidates`, the shipped balancer
    in the loop, no validation): ``iters`` iterations of each, one after another on
    the first device, against both at once, one per device."""
    import os

    from jaxpole.rl.pair import swingup_candidates
    from jaxpole.rl.policy import SHIPPED

    devices = jax.devices()
    if len(devices) < 2:
        raise SystemExit("bench_candidates needs two devices (use_all_cpu_cores)")
    runs = []
    for i, cfg in enumerate(swingup_candidates("full").values()):
        cfg = cfg.replace(handover=os.path.join(SHIPPED, "balance"),
                          validation_plants=0, iterations=iters,
                          chunk_iterations=iters)
        tr = make_train(cfg)
        chunk = jax.jit(tr.chunk)
        ts = jax.device_put(jax.jit(tr.init)(jax.random.key(0)), devices[i])
        while int(ts.buffer.size) < cfg.warmup_steps + cfg.batch_size:
            ts = jax.block_until_ready(chunk(ts)[0])  # compile, and past warm-up
        runs.append([chunk, ts])
    alone, both = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        for run in runs:
            run[1] = jax.block_until_ready(run[0](run[1])[0])
        alone.append(time.perf_counter() - t)
        t = time.perf_counter()
        out = [run[0](run[1])[0] for run in runs]  # dispatched, then awaited
        jax.block_until_ready(out)
        both.append(time.perf_counter() - t)
        for run, ts in zip(runs, out, strict=True):
            run[1] = ts
    return dict(sequential_s=statistics.median(alone),
                side_by_side_s=statistics.median(both))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--envs", type=int, nargs="+", default=[1, 16, 256, 1024, 4096])
    ap.add_argument("--iters", type=int, default=50)
    ap.add_argument("--updates", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--filter-envs", type=int, nargs="*", default=[32, 1024],
                    help="num_envs at which noise_space='ekf' is timed against "
                         "'observation' (8 updates per step at 32, the recipe's)")
    ap.add_argument("--candidate-iters", type=int, default=100,
                    help="iterations of each swing-up candidate timed side by side "
                         "against one after another (0: skip)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    print("devices:", jax.devices())
    entries = []
    base = None
    print(
        f"{'envs':>6} {'env steps/s':>12} {'updates/s':>10} {'chunk s':>8} "
        f"{'compile s':>9} {'ratio':>7}"
    )
    for n in a.envs:
        r = bench_envs(n, a.iters, a.updates, a.repeats)
        base = base or r["env_steps_per_s"]
        ratio = r["env_steps_per_s"] / base
        print(
            f"{n:>6} {r['env_steps_per_s']:>12,.0f} {r['updates_per_s']:>10,.0f} "
            f"{r['chunk_s']:>8.3f} {r['compile_s']:>9.1f} {ratio:>7.1f}"
        )
        entries.append(entry(f"env_steps_per_s[num_envs={n}]", r["env_steps_per_s"],
                             "steps/s", "num_envs=1", base))
        entries.append(entry(f"updates_per_s[num_envs={n}]", r["updates_per_s"],
                             "updates/s", None, None))
    s = bench_seeds(a.seeds, a.repeats)
    print(
        f"{a.seeds} seeds: vmapped {s['vmapped_s']:.3f} s, sequential "
        f"{s['sequential_s']:.3f} s, speed-up {s['speedup']:.2f}x"
    )
    entries.append(
        dict(
            name=f"train_{a.seeds}_seeds_vmapped",
            value=s["vmapped_s"],
            unit="s",
            baseline="sequential",
            baseline_value=s["sequential_s"],
            ratio=s["speedup"],
        )
    )
    for n in a.filter_envs:
        ups = 8 if n <= 64 else a.updates
        plain = bench_envs(n, a.iters, ups, a.repeats)
        ekf = bench_envs(n, a.iters, ups, a.repeats, noise_space="ekf")
        ratio = ekf["env_steps_per_s"] / plain["env_steps_per_s"]
        print(
            f"filter in the env, {n} envs x {ups} updates/step: "
            f"{ekf['env_steps_per_s']:,.0f} env steps/s against "
            f"{plain['env_steps_per_s']:,.0f} without ({ratio:.2f}x)"
        )
        entries.append(entry(f"env_steps_per_s[ekf,num_envs={n},updates={ups}]",
                             ekf["env_steps_per_s"], "steps/s",
                             "noise_space=observation", plain["env_steps_per_s"]))
    if a.candidate_iters:
        c = bench_candidates(a.candidate_iters, a.repeats)
        ratio = c["sequential_s"] / c["side_by_side_s"]
        print(
            f"two swing-up candidates x {a.candidate_iters} iterations: side by side "
            f"{c['side_by_side_s']:.2f} s, one after another {c['sequential_s']:.2f} s "
            f"({ratio:.2f}x)"
        )
        entries.append(dict(
            name=f"swingup_candidates_side_by_side[{a.candidate_iters}_iterations]",
            value=c["side_by_side_s"], unit="s", baseline="one after another",
            baseline_value=c["sequential_s"], ratio=ratio,
        ))
    write_json(a.json, entries)


if __name__ == "__main__":
    main()
