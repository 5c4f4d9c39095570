"""The model-based controller's evaluations and ablations (Sec. 5.2, 5.4; Fig. 9).

Sub-studies (``--only`` picks some; all write into one JSON with ``--json``):

* ``barriers``: nominal plant, exact parameters, F_max sweep, with versus without the
  log barriers (Fig. 9): outcome, max |x|, time to upright.
* ``fmax``: success rate on N Table-3 plants (controller from each plant's exact
  parameters) versus F_max, with and without barriers.
* ``table3``: N Table-3 plants; controller from each plant's exact parameters, and
  from the nominal parameters (mismatch); with and without the paper's sensor noise.
* ``noise``: success versus the sensor-noise standard deviation (exact parameters).
* ``mismatch``: week-2 style friction drift: controllers built from each plant's
  week-1 parameters, run on the same plants with F_c and k scaled; versus rebuilt
  ("re-identified") from the drifted parameters.

    nice -n 10 .venv/bin/python eval/model_based_study.py --n 4096 \
        --json eval/results/model_based_study.json
"""

from __future__ import annotations

import argparse
import json
import time

from jaxpole.parallel import use_all_cpu_cores

use_all_cpu_cores()

import jax  # noqa: E402
import numpy as np  # noqa: E402

from jaxpole.controllers import model_based_from_params  # noqa: E402
from jaxpole.evaluate import evaluate, summarize  # noqa: E402
from jaxpole.evaluate_cli import run_model_based  # noqa: E402
from jaxpole.files import write_json  # noqa: E402
from jaxpole.params import CartPoleParams, sample_params, stack_params  # noqa: E402

F_MAX_GRID = (1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0)


def _short(s):
    return dict(success_rate=s["success_rate"], failure_counts=s["failure_counts"],
                max_abs_x_p50=s["max_abs_x"]["p50"],
                max_abs_x_p95=s["max_abs_x"]["p95"],
                time_to_upright_p50=s["time_to_upright"]["p50"])


def study_barriers():
    nominal = CartPoleParams()
    batch = stack_params([nominal, nominal])
    rows = []
    for f_max in F_MAX_GRID:
        row = {"f_max": f_max}
        for bar in (True, False):
            m = evaluate(model_based_from_params(nominal, f_max=f_max, barriers=bar),
                         batch, jax.random.PRNGKey(0))
            tag = "with" if bar else "without"
            row[f"{tag}_failure"] = int(m.failure[0])
            row[f"{tag}_max_abs_x"] = float(m.max_abs_x[0])
            row[f"{tag}_time_to_upright"] = float(m.time_to_upright[0])
        rows.append(row)
        print("barriers", json.dumps(row), flush=True)
    return rows


def study_fmax(plants):
    rows = []
    for f_max in F_MAX_GRID:
        for bar in (True, False):
            m, sec = run_model_based(plants, build="exact", f_max=f_max, barriers=bar)
            row = dict(f_max=f_max, barriers=bar, seconds=sec, **_short(summarize(m)))
            rows.append(row)
            print("fmax", json.dumps(row), flush=True)
    return rows


def study_table3(plants):
    rows = []
    for build in ("exact", "nominal"):
        for noise in (False, True):
            m, sec = run_model_based(plants, build=build, noise=noise)
            row = dict(build=build, noise=noise, seconds=sec, **_short(summarize(m)))
            rows.append(row)
            print("table3", json.dumps(row), flush=True)
    return rows


def study_noise(plants):
    """Success versus sensor-noise level (std on every state; paper: 0.1)."""
    from jaxpole.plant import Realism

    rows = []
    ctrl = model_based_from_params(plants)
    shard = plants.batch_shape[0] % jax.local_device_count() == 0
    for std in (0.0, 0.001, 0.003, 0.01, 0.03, 0.1):
        m = evaluate(ctrl, plants, jax.random.PRNGKey(0), batched_controller=True,
                     realism=Realism(noise_std=np.full(4, std)), shard=shard)
        row = dict(noise_std=std, **_short(summarize(m)))
        rows.append(row)
        print("noise", json.dumps(row), flush=True)
    return rows


def study_mismatch(plants):
    rows = []
    for fc_scale, k_scale in ((1.0, 1.0), (0.7, 1.0), (1.3, 1.0), (1.0, 0.75),
                              (1.0, 1.25), (1.3, 1.25), (0.7, 0.75)):
        drifted = plants.replace(
            coulomb_friction=plants.coulomb_friction * fc_scale,
            viscous_friction=plants.viscous_friction * k_scale)
        old = model_based_from_params(plants)  # week-1 identification
        new = model_based_from_params(drifted)  # re-identified
        row = dict(fc_scale=fc_scale, k_scale=k_scale)
        for tag, ctrl in (("old_params", old), ("reidentified", new)):
            m = evaluate(ctrl, drifted, jax.random.PRNGKey(0), batched_controller=True,
                         shard=plants.batch_shape[0] % jax.local_device_count() == 0)
            row[tag] = float(np.mean(m.success))
        rows.append(row)
        print("mismatch", json.dumps(row), flush=True)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=4096, help="Table-3 plants")
    ap.add_argument("--seed", type=int, default=42, help="plant sample seed")
    ap.add_argument("--only", nargs="*", default=None,
                    choices=("barriers", "fmax", "table3", "mismatch", "noise"))
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    plants = sample_params(jax.random.PRNGKey(args.seed), n=args.n)
    todo = args.only or ("barriers", "fmax", "table3", "mismatch", "noise")
    out = {"n": args.n, "seed": args.seed, "devices": [str(d) for d in jax.devices()]}
    t0 = time.perf_counter()
    for name in todo:
        out[name] = study_barriers() if name == "barriers" else globals()[
            f"study_{name}"](plants)
    out["seconds"] = time.perf_counter() - t0
    if args.json:
        write_json(args.json, out, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
