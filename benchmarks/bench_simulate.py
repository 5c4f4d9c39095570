"""Simulator benchmark: batched closed-loop rollouts, JAX versus vectorised NumPy.

B plants (Table 3) x 1000 steps of 0.01 s, float32, RK4, exact stick-slip friction,
under a linear state-feedback law, full trajectories kept. The baseline is the same
model written in vectorised NumPy (benchmarks/numpy_sim.py), run in the same process.
Compile time is reported apart from the steady-state run time (median of repeats).

    python benchmarks/bench_simulate.py [--batch 4096 16384] [--json PATH]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(__file__))

from jaxpole.parallel import use_all_cpu_cores  # noqa: E402

use_all_cpu_cores()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from common import device_report, entry, median_time, write_json  # noqa: E402
from numpy_sim import simulate_linear_feedback  # noqa: E402

from jaxpole.controllers.base import make_linear_feedback  # noqa: E402
from jaxpole.parallel import shard_batch  # noqa: E402
from jaxpole.params import sample_params  # noqa: E402
from jaxpole.simulate import simulate_batch  # noqa: E402

GAIN = np.array([-4.4721, -6.3036, -49.6229, -10.8670])
N_STEPS, DT = 1000, 0.01


def _inputs(batch):
    plants = sample_params(jax.random.key(0), n=batch)
    rng = np.random.default_rng(0)
    states = np.zeros((batch, 4), np.float32)
    states[:, 2] = rng.uniform(-0.15, 0.15, batch)
    return plants, jnp.asarray(states), jax.random.split(jax.random.key(1), batch)


def _rollout(plants, states, keys):
    r = simulate_batch(
        plants,
        make_linear_feedback(GAIN),
        states,
        keys,
        n_steps=N_STEPS,
        dt=DT,
        method="rk4",
        friction="exact",
        record_observations=False,
    )
    return r.states, r.forces, r.rail_hit


def bench_jax(batch, sharded):
    args = _inputs(batch)
    if sharded:
        args = shard_batch(args)
    fn = jax.jit(_rollout)
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    run = lambda: jax.block_until_ready(compiled(*args))  # noqa: E731
    run()
    return median_time(run), compile_s, np.asarray(compiled(*args)[0][:, -1])


def bench_numpy(batch):
    plants, states, _ = _inputs(batch)
    p = {k: np.asarray(v, np.float32) for k, v in plants.asdict().items()}
    s0 = np.asarray(states)
    final = {}

    def run():
        final["s"] = simulate_linear_feedback(
            p, s0, GAIN.astype(np.float32), N_STEPS, np.float32(DT)
        )[:, -1]

    return median_time(run, repeats=3), final["s"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, nargs="+", default=[4096, 16384])
    ap.add_argument("--json", default=None, help="write results as JSON to this path")
    args = ap.parse_args(argv)
    print(f"device: {device_report()}")
    print(f"rollout: {N_STEPS} steps x dt={DT}, RK4, exact friction, float32")
    entries = []
    for batch in args.batch:
        np_s, np_final = bench_numpy(batch)
        one_s, one_c, _ = bench_jax(batch, sharded=False)
        all_s, all_c, jax_final = bench_jax(batch, sharded=True)
        sps = lambda t, b=batch: b * N_STEPS / t  # noqa: E731
        agree = np.nanmax(np.abs(jax_final - np_final))
        print(
            f"B={batch:6d}  numpy {sps(np_s):12.4g} steps/s | "
            f"jax 1 device {sps(one_s):12.4g} steps/s (x{np_s / one_s:.2f}, compile "
            f"{one_c:.1f}s) | jax {jax.device_count()} devices {sps(all_s):12.4g} "
            f"steps/s (x{np_s / all_s:.2f}, compile {all_c:.1f}s) | "
            f"max |final state diff| {agree:.2e}"
        )
        entries += [
            entry(
                f"simulate_B{batch}_jax_sharded",
                sps(all_s),
                "plant-steps/s",
                "numpy_vectorised",
                sps(np_s),
            ),
            entry(
                f"simulate_B{batch}_jax_1device",
                sps(one_s),
                "plant-steps/s",
                "numpy_vectorised",
                sps(np_s),
            ),
            entry(f"simulate_B{batch}_compile", all_c, "s", "none", None),
        ]
    write_json(args.json, entries)


if __name__ == "__main__":
    main()
