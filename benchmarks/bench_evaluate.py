"""Benchmark: one jitted evaluation of 4096 plants x 20 s at 100 Hz vs one at a time.

The controller is the model-based controller built from each plant's exact parameters
(batched controller data), exact stick-slip friction, RK4. Three timings, same process:

* ``batched_sharded``: `jaxpole.evaluate.evaluate` on all B plants in one call, the
  batch sharded over every CPU device;
* ``batched``: the same, one device;
* baseline ``one_at_a_time``: the same jitted evaluation called on one plant at a time
  (compiled once for B = 1), timed on ``--seq-plants`` plants and scaled to B.

Compile time is measured apart (first call); steady state is the median of
``--repeats`` calls after ``block_until_ready``.

    nice -n 10 .venv/bin/python benchmarks/bench_evaluate.py \
        --json benchmarks/results.json
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from jaxpole.parallel import use_all_cpu_cores

use_all_cpu_cores()

import jax  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import (  # noqa: E402
    device_report,
    entry,
    first_and_median_time,
    write_json,
)

from jaxpole.controllers import model_based_from_params  # noqa: E402
from jaxpole.evaluate import evaluate  # noqa: E402
from jaxpole.params import sample_params  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=4096)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seq-plants", type=int, default=32)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    print("device:", device_report())
    plants = sample_params(jax.random.PRNGKey(42), n=args.n)
    ctrl = model_based_from_params(plants)
    key = jax.random.PRNGKey(0)
    kw = dict(duration=args.duration, batched_controller=True)

    c_sh, t_sh = first_and_median_time(
        lambda: evaluate(ctrl, plants, key, shard=True, **kw), args.repeats
    )
    c_b, t_b = first_and_median_time(
        lambda: evaluate(ctrl, plants, key, **kw), args.repeats
    )

    def pick(tree, i):
        return jax.tree_util.tree_map(lambda v: v[i : i + 1], tree)

    singles = [(pick(plants, i), pick(ctrl, i)) for i in range(args.seq_plants)]
    t0 = time.perf_counter()
    jax.block_until_ready(evaluate(singles[0][1], singles[0][0], key, **kw))
    c_1 = time.perf_counter() - t0

    def loop():
        return [evaluate(c, p, key, **kw) for p, c in singles]

    _, t_loop = first_and_median_time(loop, max(1, args.repeats - 1))
    t_seq = t_loop / args.seq_plants * args.n
    steps = int(round(args.duration / 0.01))
    print(f"{args.n} plants x {args.duration} s ({steps} steps at 100 Hz)")
    print(
        f"batched, sharded over {jax.local_device_count()} devices: {t_sh:.2f} s "
        f"(first call incl. compile {c_sh:.2f} s)"
    )
    print(f"batched, one device: {t_b:.2f} s (first call {c_b:.2f} s)")
    print(
        f"one plant at a time: {t_loop / args.seq_plants * 1e3:.1f} ms/plant "
        f"(first call {c_1:.2f} s) -> {t_seq:.1f} s for {args.n} plants "
        f"(scaled from {args.seq_plants})"
    )
    print(f"speed-up: sharded {t_seq / t_sh:.0f}x, one device {t_seq / t_b:.0f}x")
    # throughput in 20-s episodes per second; ratio = speed-up (higher is better)
    seq_rate = args.n / t_seq
    tag = f"evaluate_model_based_{args.n}x{args.duration:g}s"
    entries = [
        entry(
            f"{tag}_batched_sharded",
            args.n / t_sh,
            "episodes/s",
            "one_plant_at_a_time",
            seq_rate,
        ),
        entry(
            f"{tag}_batched_one_device",
            args.n / t_b,
            "episodes/s",
            "one_plant_at_a_time",
            seq_rate,
        ),
        entry(
            f"{tag}_steady_vs_first_call",
            1.0 / t_sh,
            "1/s",
            "first_call_incl_compile",
            1.0 / c_sh,
        ),
    ]
    write_json(args.json, entries)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
