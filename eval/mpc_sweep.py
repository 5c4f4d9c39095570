"""Choose the MPC's cost defaults (`jaxpole.controllers.make_mpc`) by measurement.

Random search over a grid of the cost's weights (every one a data leaf, so each
sensing condition compiles once): each configuration is scored on ``--n`` tuning
plants (`sample_params(PRNGKey(--seed))`, 20 s from hanging, the plant at 1 ms) with
lab sensing and at the paper's noise behind the EKF on the nominal plant. One line per
configuration, all of them to ``--json``. The chosen defaults are then checked on
held-out plants with ``eval/mpc_score.py`` (its default plants, seed 123).

    nice -n 10 .venv/bin/python eval/mpc_sweep.py --n 200 --samples 40 \\
        --json eval/results/mpc_sweep.json
"""

from __future__ import annotations

import argparse
import itertools
import json
import random
import time

from jaxpole.parallel import use_all_cpu_cores

use_all_cpu_cores()

import jax  # noqa: E402

from jaxpole.controllers import make_filtered, make_mpc  # noqa: E402
from jaxpole.evaluate import evaluate, summarize  # noqa: E402
from jaxpole.experiments.scoring import scoring_substeps  # noqa: E402
from jaxpole.files import write_json  # noqa: E402
from jaxpole.params import nominal, sample_params  # noqa: E402
from jaxpole.plant import lab_sensing, paper_sensor_noise  # noqa: E402

GRID = {
    "energy_weight": [300.0, 400.0, 600.0, 800.0],
    "energy_rate": [50.0, 100.0, 150.0],
    "rail_weight": [1.0e4, 2.0e4, 3.0e4],
    "rail_margin": [0.12, 0.15],
    "smoothing": [0.1, 0.2],
    "q": [(20.0, 5.0, 10.0, 1.0), (40.0, 5.0, 10.0, 1.0), (20.0, 10.0, 10.0, 1.0)],
    "balance_angle": [0.2, 0.3],
    "balance_q": [(20.0, 5.0, 100.0, 50.0), (40.0, 10.0, 100.0, 50.0)],
}


def score(kw: dict, plants, condition: str) -> dict:
    ctrl = make_mpc(nominal(), **kw)
    realism = paper_sensor_noise() if condition == "ekf" else lab_sensing()
    if condition == "ekf":
        ctrl = make_filtered(ctrl, nominal(), realism)
    m = evaluate(ctrl, plants, jax.random.PRNGKey(0), substeps=scoring_substeps(),
                 realism=realism, shard=plants.batch_shape[0] % jax.device_count() == 0)
    s = summarize(m)
    return {"success": s["success_rate"], "failures": s["failure_counts"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--seed", type=int, default=7, help="tuning plants' key")
    ap.add_argument("--samples", type=int, default=40,
                    help="configurations drawn from the grid (the defaults first)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    plants = sample_params(jax.random.PRNGKey(a.seed), n=a.n)
    grid = [dict(zip(GRID, v, strict=True)) for v in itertools.product(*GRID.values())]
    configs = [{}] + random.Random(a.seed).sample(grid, min(a.samples, len(grid)))
    rows = []
    for kw in configs:
        t0 = time.perf_counter()
        row = {"config": kw} | {c: score(kw, plants, c) for c in ("lab", "ekf")}
        row["seconds"] = time.perf_counter() - t0
        rows.append(row)
        print(json.dumps(kw), {c: round(100 * row[c]["success"], 1)
                               for c in ("lab", "ekf")}, flush=True)
        if a.json:  # after every row: an interrupted sweep keeps what it measured
            write_json(a.json, {"n": a.n, "seed": a.seed, "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
