"""Which integration step scores a controller on converged dynamics?

Scores the shipped DDPG pair (`jaxpole.load_policy`) and the paper's model-based
controller (from the nominal plant, and from each plant's own parameters) on the same
Table 3 plants, start states and noise draws, with the plant integrated at several
steps: the controllers and sensors keep their 10 ms sample (the study's ``DT``), the
plant's RK4 with exact stick-slip friction takes ``DT / substeps`` per sub-step.
Sensing: lab, and the paper's noise behind the EKF (as the study).
Prints each success rate with its 95 % Wilson interval and whether it lies within the
finest step's interval, and writes the table as JSON.

    .venv/bin/python eval/scoring_step.py --n 300 --json eval/results/scoring_step.json
"""

from __future__ import annotations

import argparse
import json
import time

from jaxpole.parallel import use_all_cpu_cores

use_all_cpu_cores()

import jax  # noqa: E402

from jaxpole.controllers import make_filtered, model_based_from_params  # noqa: E402
from jaxpole.controllers.observer import NOMINAL_MODEL, OWN_MODEL  # noqa: E402
from jaxpole.evaluate import evaluate, summarize  # noqa: E402
from jaxpole.experiments import scenario  # noqa: E402
from jaxpole.files import write_json  # noqa: E402
from jaxpole.params import nominal, sample_params, table3_ranges  # noqa: E402
from jaxpole.plant import SAMPLE_PERIOD as DT  # noqa: E402 - the study's sample [s]
from jaxpole.rl import load_policy  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=300, help="plants (even)")
    parser.add_argument("--substeps", type=int, nargs="+", default=[1, 5, 10, 100],
                        help="sub-steps per 10 ms (1: 10 ms, 10: 1 ms, 100: 0.1 ms)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", help="write the table here")
    parser.add_argument("--table", metavar="JSON",
                        help="only print the table of a JSON this script wrote")
    args = parser.parse_args(argv)
    if args.table:
        with open(args.table) as f:
            rows = json.load(f)["rows"]
        names = list(dict.fromkeys(r["controller"] for r in rows))
        conditions = list(dict.fromkeys(r["sensing"] for r in rows))
        _table(rows, names, conditions, sorted({r["substeps"] for r in rows}))
        return 0

    k_plants, k_trials = jax.random.split(jax.random.key(args.seed))
    plants = sample_params(k_plants, table3_ranges(), n=args.n)
    trials = scenario.trials(nominal(), args.n, k_trials).replace(params=plants)
    # name: (controller, the filter's model and settings, batched)
    controllers = {
        "ddpg_shipped": (load_policy(), nominal(), NOMINAL_MODEL, False),
        "model_based_nominal": (model_based_from_params(nominal()), nominal(),
                                NOMINAL_MODEL, False),
        "model_based_exact": (model_based_from_params(plants), plants, OWN_MODEL,
                              True),
    }
    lab, noise = (scenario.sensing_conditions()[c] for c in ("lab", "paper_noise"))
    conditions = ("lab", scenario.FILTERED)
    rows = []
    for name, (raw, model, settings, batched) in controllers.items():
        for cond in conditions:
            realism = lab if cond == "lab" else noise
            ctrl = raw if cond == "lab" else make_filtered(raw, model, noise,
                                                           **settings)
            for sub in args.substeps:
                t0 = time.perf_counter()
                s = summarize(jax.block_until_ready(evaluate(
                    ctrl, plants, trials.key, states0=trials.states0, duration=20.0,
                    dt=DT, substeps=sub, realism=realism,
                    batched_controller=batched, shard=args.n % 2 == 0)))
                rows.append(dict(controller=name, sensing=cond, substeps=sub,
                                 step_ms=1e3 * DT / sub, n=s["n"],
                                 success_rate=s["success_rate"],
                                 ci95=s["success_ci95"],
                                 failures=s["failure_counts"],
                                 seconds=time.perf_counter() - t0))
                r = rows[-1]
                print(f"{name:22s} {cond:12s} {r['step_ms']:5.2f} ms  "
                      f"{100 * r['success_rate']:5.1f} % [{100 * r['ci95'][0]:.1f}, "
                      f"{100 * r['ci95'][1]:.1f}]  {r['seconds']:.1f} s", flush=True)
    _table(rows, list(controllers), conditions, args.substeps)
    if args.json:
        write_json(args.json, dict(n=args.n, seed=args.seed, dt=DT, rows=rows))
    return 0


def _table(rows, names, conditions, substeps) -> None:
    """Mark each row within the finest step's interval and print the table."""
    finest = max(substeps)
    for r in rows:
        ref = next(q for q in rows if q["controller"] == r["controller"]
                   and q["sensing"] == r["sensing"] and q["substeps"] == finest)
        lo, hi = ref["ci95"]
        r["within_finest_ci"] = bool(lo - 1e-9 <= r["success_rate"] <= hi + 1e-9)
    print("\n| controller | sensing | " + " | ".join(
        f"{1e3 * DT / s:g} ms" for s in substeps) + " |")
    print("| --- | --- |" + " --- |" * len(substeps))
    for name in names:
        for cond in conditions:
            cells = []
            for sub in substeps:
                r = next(q for q in rows if q["controller"] == name
                         and q["sensing"] == cond and q["substeps"] == sub)
                mark = "" if r["within_finest_ci"] else " *"
                lo, hi = (100 * v for v in r["ci95"])
                cells.append(f"{100 * r['success_rate']:.1f} % [{lo:.1f}, {hi:.1f}]"
                             f"{mark}")
            print(f"| {name} | {cond} | " + " | ".join(cells) + " |")
    print("(* outside the finest step's 95 % Wilson interval)")


if __name__ == "__main__":
    raise SystemExit(main())
