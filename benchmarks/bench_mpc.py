"""Benchmark: the MPC controller (`jaxpole.controllers.make_mpc`) beside the paper's
model-based controller and the shipped DDPG pair (`jaxpole.load_policy()`), same
process, as ratios.

Two figures per controller, all three built from the nominal plant (and the step
time of the MPC's gradient method, ``method="gradient"``, beside its iLQR default):

* ``step``: one control step (``act``) of one plant, jitted, on one CPU device
  (median over ``--calls`` calls after a warm-up; the MPC from the hanging state,
  its warm start carried from call to call);
* ``scoring``: `jaxpole.evaluate` of ``--plants`` Table-3 plants x 20 s from hanging
  as the study scores them (10 ms samples, the plant integrated at
  `jaxpole.experiments.scoring.SCORING_STEP`, 1 ms), lab sensing, the batch sharded
  over every CPU device; compile time apart (ahead of time), steady state the
  median of ``--repeats`` runs.

    nice -n 10 .venv/bin/python benchmarks/bench_mpc.py [--plants 1000] \\
        [--json benchmarks/results.json]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

from jaxpole.parallel import use_all_cpu_cores

use_all_cpu_cores()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import device_report, entry, median_time, write_json  # noqa: E402

from jaxpole.controllers import make_mpc, model_based_from_params  # noqa: E402
from jaxpole.evaluate import compile_evaluation  # noqa: E402
from jaxpole.experiments.scoring import SCORING_STEP, scoring_substeps  # noqa: E402
from jaxpole.params import nominal, sample_params  # noqa: E402
from jaxpole.plant import SAMPLE_PERIOD as DT  # noqa: E402
from jaxpole.plant import lab_sensing  # noqa: E402
from jaxpole.rl import load_policy  # noqa: E402


def step_time(ctrl, calls: int) -> float:
    """Median seconds of one jitted ``act`` on one device (one plant)."""
    act = jax.jit(ctrl.act)  # uncommitted inputs: the default (first) device
    state = ctrl.init(jax.random.PRNGKey(0))
    obs = jnp.array([0.0, 0.0, jnp.pi, 0.0])
    key = jax.random.PRNGKey(1)
    force, state = jax.block_until_ready(act(state, obs, key))
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(calls):
            force, state = act(state, obs, key)
        jax.block_until_ready(force)
        times.append((time.perf_counter() - t0) / calls)
    return statistics.median(times)


def scoring_time(ctrl, plants, repeats: int) -> tuple[float, float]:
    """(compile seconds, median run seconds) of one sharded evaluation."""
    shard = plants.batch_shape[0] % jax.local_device_count() == 0
    t0 = time.perf_counter()
    run = compile_evaluation(ctrl, plants, jax.random.PRNGKey(0), dt=DT,
                             substeps=scoring_substeps(), realism=lab_sensing(),
                             shard=shard)
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(run())
    return compile_s, median_time(lambda: jax.block_until_ready(run()), repeats)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--plants", type=int, default=1000)
    ap.add_argument("--calls", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    ctrls = {
        "mpc": make_mpc(nominal()),
        "paper": model_based_from_params(nominal()),
        "ddpg": load_policy(),
    }
    print(device_report())
    steps = {name: step_time(c, a.calls) for name, c in ctrls.items()}
    # the shooting alternative (make_mpc(method="gradient")): per step only
    steps["mpc_gradient"] = step_time(make_mpc(nominal(), method="gradient"), a.calls)
    for name, t in steps.items():
        print(f"{name}: one control step of one plant {1e3 * t:.3f} ms")
    plants = sample_params(jax.random.PRNGKey(123), n=a.plants)
    scores = {name: scoring_time(c, plants, a.repeats) for name, c in ctrls.items()}
    for name, (tc, tr) in scores.items():
        print(f"{name}: scoring {a.plants} plants x 20 s at {SCORING_STEP} s: "
              f"{tr:.1f} s (compile {tc:.1f} s)")
    print(f"mpc / paper: step {steps['mpc'] / steps['paper']:.1f}x, scoring "
          f"{scores['mpc'][1] / scores['paper'][1]:.1f}x; mpc / ddpg: step "
          f"{steps['mpc'] / steps['ddpg']:.1f}x, scoring "
          f"{scores['mpc'][1] / scores['ddpg'][1]:.1f}x")
    entries = []
    for base in ("paper", "ddpg"):
        entries.append(entry(f"mpc_step_one_plant_vs_{base}", 1.0 / steps["mpc"],
                             "steps/s", f"{base} controller, one plant",
                             1.0 / steps[base]))
        entries.append(entry(f"mpc_scoring_{a.plants}_plants_vs_{base}",
                             a.plants / scores["mpc"][1], "episodes/s",
                             f"{base} controller, same plants",
                             a.plants / scores[base][1]))
    entries.append(entry("mpc_step_one_plant_vs_gradient_method", 1.0 / steps["mpc"],
                         "steps/s", "make_mpc(method='gradient'), one plant",
                         1.0 / steps["mpc_gradient"]))
    write_json(a.json, entries)


if __name__ == "__main__":
    main()
