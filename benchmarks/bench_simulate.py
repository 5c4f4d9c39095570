"""Simulator benchmark: batched closed-loop rollouts, JAX versus vectorised NumPy.

B plants (Table 3) x 1000 steps of 0.01 s, float32, RK4, in both friction modes
(exact stick-slip and smooth), under a linear state-feedback law, full trajectories
kept. The baseline is the same model written in vectorised NumPy
(`jaxpole.testing.numpy_plant`), run in the same process, its runs interleaved with
jaxpole's so that both see the same load. Compile time is reported apart from the
steady-state run time (median of repeats).

    python benchmarks/bench_simulate.py [--batch 4096 16384] [--friction exact smooth]
        [--repeats 3] [--json PATH]
"""

from __future__ import annotations

import argparse
import functools
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(__file__))

from jaxpole.parallel import use_all_cpu_cores  # noqa: E402

use_all_cpu_cores()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from common import device_report, entry, write_json  # noqa: E402

from jaxpole.controllers.base import make_linear_feedback  # noqa: E402
from jaxpole.parallel import shard_batch  # noqa: E402
from jaxpole.params import sample_params  # noqa: E402
from jaxpole.simulate import simulate_batch  # noqa: E402
from jaxpole.testing.numpy_plant import rollout_linear_feedback  # noqa: E402

GAIN = np.array([-4.4721, -6.3036, -49.6229, -10.8670])
N_STEPS, DT = 1000, 0.01


def _inputs(batch):
    plants = sample_params(jax.random.key(0), n=batch)
    rng = np.random.default_rng(0)
    states = np.zeros((batch, 4), np.float32)
    states[:, 2] = rng.uniform(-0.15, 0.15, batch)
    return plants, jnp.asarray(states), jax.random.split(jax.random.key(1), batch)


def _rollout(plants, states, keys, friction):
    r = simulate_batch(
        plants,
        make_linear_feedback(GAIN),
        states,
        keys,
        n_steps=N_STEPS,
        dt=DT,
        method="rk4",
        friction=friction,
        record_observations=False,
    )
    return r.states, r.forces, r.rail_hit


def compile_jax(batch, friction, sharded):
    """The compiled rollout, its arguments and the compile time [s]."""
    args = _inputs(batch)
    if sharded:
        args = shard_batch(args)
    fn = jax.jit(functools.partial(_rollout, friction=friction))
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(*args))
    return compiled, args, compile_s


def numpy_runner(batch, friction):
    plants, states, _ = _inputs(batch)
    p = {k: np.asarray(v, np.float32) for k, v in plants.asdict().items()}
    s0 = np.asarray(states)
    final = {}

    def run():
        final["s"] = rollout_linear_feedback(
            p, s0, GAIN.astype(np.float32), N_STEPS, np.float32(DT), friction=friction
        )[:, -1]

    return run, final


def bench(batch, friction, repeats):
    """Median run times [s]: NumPy, jax on one device, jax sharded; interleaved."""
    np_run, np_final = numpy_runner(batch, friction)
    one, one_args, _ = compile_jax(batch, friction, sharded=False)
    all_, all_args, compile_s = compile_jax(batch, friction, sharded=True)
    times = {"numpy": [], "one": [], "all": []}
    for _ in range(repeats):
        for name, run in (
            ("numpy", np_run),
            ("one", lambda: jax.block_until_ready(one(*one_args))),
            ("all", lambda: jax.block_until_ready(all_(*all_args))),
        ):
            t0 = time.perf_counter()
            run()
            times[name].append(time.perf_counter() - t0)
    jax_final = np.asarray(all_(*all_args)[0][:, -1])
    agree = float(np.nanmax(np.abs(jax_final - np_final["s"])))
    med = {k: statistics.median(v) for k, v in times.items()}
    return med, compile_s, agree


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, nargs="+", default=[4096, 16384])
    ap.add_argument("--friction", nargs="+", default=["exact", "smooth"],
                    choices=["exact", "smooth"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None, help="write results as JSON to this path")
    args = ap.parse_args(argv)
    print(f"device: {device_report()}")
    print(f"rollout: {N_STEPS} steps x dt={DT}, RK4, float32; NumPy interleaved")
    entries = []
    for batch in args.batch:
        for friction in args.friction:
            med, compile_s, agree = bench(batch, friction, args.repeats)
            sps = {k: batch * N_STEPS / t for k, t in med.items()}
            print(
                f"B={batch:6d} {friction:6s} numpy {sps['numpy']:10.4g} steps/s | "
                f"jax 1 device {sps['one']:10.4g} (x{sps['one'] / sps['numpy']:.2f})"
                f" | jax {jax.device_count()} devices {sps['all']:10.4g} "
                f"(x{sps['all'] / sps['numpy']:.2f}, compile {compile_s:.1f}s) | "
                f"max |final state diff| {agree:.2e}"
            )
            name = f"simulate_B{batch}_{friction}"
            entries += [
                entry(f"{name}_jax_sharded", sps["all"], "plant-steps/s",
                      "numpy_vectorised", sps["numpy"]),
                entry(f"{name}_jax_1device", sps["one"], "plant-steps/s",
                      "numpy_vectorised", sps["numpy"]),
                entry(f"{name}_compile", compile_s, "s", "none", None),
            ]
    write_json(args.json, entries)


if __name__ == "__main__":
    main()
