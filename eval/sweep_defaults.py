"""Choose the swing-up defaults (F_max, k_x, x_max, k_v, v_max) by measurement.

Grid search of the model-based controller built from each plant's exact parameters,
on N plants sampled from Table 3, exact stick-slip friction, no sensor noise; prints
one line per configuration and writes all of them to --json. Every configuration has
the same pytree structure, so the evaluation compiles once.

    nice -n 10 .venv/bin/python eval/sweep_defaults.py --n 256 \
        --json eval/results/sweep_defaults.json
"""

from __future__ import annotations

import argparse
import itertools
import json
import time

from jaxpole.parallel import use_all_cpu_cores

use_all_cpu_cores()

import jax  # noqa: E402

from jaxpole.controllers import model_based_from_params  # noqa: E402
from jaxpole.evaluate import evaluate, summarize  # noqa: E402
from jaxpole.files import write_json  # noqa: E402
from jaxpole.params import sample_params  # noqa: E402

GRID = {
    "f_max": [2.0, 2.5, 3.0, 4.0],
    "k_x": [1.0, 2.0, 4.0, 8.0],
    "x_max": [0.15, 0.2],
    "k_v": [0.0, 1.0, 3.0],
    "v_max": [1.5, 2.5],
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=256, help="plants (multiple of 2)")
    ap.add_argument("--seed", type=int, default=1, help="plant sample seed")
    ap.add_argument("--json", default=None, help="write results here")
    ap.add_argument("--grid", default=None,
                    help='JSON dict overriding GRID, e.g. \'{"f_max": [1.5, 2]}\'')
    args = ap.parse_args(argv)
    plants = sample_params(jax.random.PRNGKey(args.seed), n=args.n)
    grid = dict(GRID, **(json.loads(args.grid) if args.grid else {}))
    rows = []
    names = list(grid)
    for values in itertools.product(*(grid[k] for k in names)):
        cfg = dict(zip(names, values, strict=True))
        if cfg["k_v"] == 0.0 and cfg["v_max"] != grid["v_max"][0]:
            continue  # v_max is irrelevant without the velocity barrier
        t0 = time.perf_counter()
        ctrl = model_based_from_params(plants, **cfg)
        m = evaluate(ctrl, plants, jax.random.PRNGKey(0), batched_controller=True,
                     shard=True)
        s = summarize(m)
        row = dict(cfg, success_rate=s["success_rate"],
                   failure_counts=s["failure_counts"],
                   max_abs_x_p95=s["max_abs_x"]["p95"],
                   seconds=time.perf_counter() - t0)
        rows.append(row)
        print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v)
                          for k, v in row.items()}), flush=True)
    best = max(rows, key=lambda r: r["success_rate"])
    print("best:", json.dumps(best))
    if args.json:
        write_json(args.json, {"n": args.n, "seed": args.seed, "grid": grid,
                               "rows": rows, "best": best}, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
