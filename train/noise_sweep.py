"""Success against sensor-noise variance (same noise on all four measured states, as
Sec. 4.3 of the paper): a DDPG pair and the model-based controller with exact plant
parameters, on the same Table-3 plants (20 s from hanging, jaxpole.evaluate, the
plant integrated at `jaxpole.plant.SCORING_STEP`), each
fed the raw measurements and the estimate of an extended Kalman filter
(`jaxpole.controllers.make_filtered`: on the nominal plant for the pair, on each
plant's own parameters for the model-based controller).

    .venv/bin/python train/noise_sweep.py --dir jaxpole/policies --n 1000 \
        --variances 0 1e-4 1e-3 3e-3 1e-2 [--json out.json]
"""

from jaxpole.parallel import use_all_cpu_cores

use_all_cpu_cores()

import argparse  # noqa: E402

import jax  # noqa: E402

from jaxpole.controllers import make_filtered, model_based_from_params  # noqa: E402
from jaxpole.controllers.observer import OWN_MODEL  # noqa: E402
from jaxpole.evaluate import evaluate, summarize  # noqa: E402
from jaxpole.files import write_json  # noqa: E402
from jaxpole.params import nominal, sample_params  # noqa: E402
from jaxpole.plant import SCORING_STEP, paper_sensor_noise, scoring_substeps  # noqa: E402,E501
from jaxpole.rl.policy import load_policy  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", default=None)
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=123)
    ap.add_argument("--variances", type=float, nargs="+",
                    default=[0.0, 1e-4, 1e-3, 3e-3, 1e-2])
    ap.add_argument("--json")
    a = ap.parse_args()
    rl = load_policy(a.dir)  # None: the shipped pair
    kp, ke = jax.random.split(jax.random.key(a.seed))
    plants = sample_params(kp, n=a.n)
    mb = model_based_from_params(plants)
    sub = dict(shard=True, substeps=scoring_substeps())  # the plant at SCORING_STEP
    rows = []
    for v in a.variances:
        realism = paper_sensor_noise(v) if v > 0 else None
        r = summarize(evaluate(rl, plants, ke, realism=realism, **sub))
        m = summarize(evaluate(mb, plants, ke, realism=realism,
                               batched_controller=True, **sub))
        row = dict(variance=v, scoring_step_s=SCORING_STEP, ddpg=r["success_rate"],
                   model_based=m["success_rate"],
                   ddpg_failures=r["failure_counts"],
                   model_based_failures=m["failure_counts"],
                   ddpg_ekf=None, model_based_ekf=None)
        if realism is not None:  # with exact sensing there is nothing to filter
            rf = summarize(evaluate(make_filtered(rl, nominal(), realism), plants, ke,
                                    realism=realism, **sub))
            mf = summarize(evaluate(
                make_filtered(mb, plants, realism, **OWN_MODEL),
                plants, ke, realism=realism, batched_controller=True, **sub))
            row.update(ddpg_ekf=rf["success_rate"],
                       model_based_ekf=mf["success_rate"],
                       ddpg_ekf_failures=rf["failure_counts"],
                       model_based_ekf_failures=mf["failure_counts"])
        rows.append(row)
        ekf = ("" if realism is None else f"  with EKF: ddpg {row['ddpg_ekf']:.3f}  "
               f"model-based {row['model_based_ekf']:.3f}")
        print(f"variance {v:g}: ddpg {r['success_rate']:.3f}  model-based "
              f"{m['success_rate']:.3f}{ekf}", flush=True)
    if a.json:
        write_json(a.json, rows)


if __name__ == "__main__":
    main()
