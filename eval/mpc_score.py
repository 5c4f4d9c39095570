"""Score the MPC (`jaxpole.controllers.make_mpc`, nominal model) on Table 3 plants.

    python eval/mpc_score.py --n 200                # lab sensing
    python eval/mpc_score.py --n 200 --ekf          # paper noise behind the EKF

The plants are `sample_params(PRNGKey(--seed), n)`, the episodes key `--key`, 20 s
from the hanging pole with the plant integrated at the scoring step (1 ms). Prints
the summary (success, its Wilson 95 % interval, failure counts) as JSON.
"""

import argparse

import jax

from jaxpole import evaluate, nominal, sample_params, summarize
from jaxpole.controllers import make_filtered, make_mpc
from jaxpole.experiments.scoring import scoring_substeps
from jaxpole.files import dumps
from jaxpole.plant import lab_sensing, paper_sensor_noise


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python eval/mpc_score.py")
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--seed", type=int, default=123)
    ap.add_argument("--key", type=int, default=0)
    ap.add_argument("--ekf", action="store_true",
                    help="paper noise, the EKF on the nominal plant in front")
    a = ap.parse_args(argv)
    ctrl = make_mpc(nominal())
    realism = paper_sensor_noise() if a.ekf else lab_sensing()
    if a.ekf:
        ctrl = make_filtered(ctrl, nominal(), realism)
    metrics = evaluate(ctrl, sample_params(jax.random.PRNGKey(a.seed), n=a.n),
                       jax.random.PRNGKey(a.key), substeps=scoring_substeps(),
                       realism=realism)
    s = summarize(metrics)
    print(dumps({k: s[k] for k in ("success_rate", "success_ci95", "failure_counts")}
                | {"n": a.n, "ekf": a.ekf}))


if __name__ == "__main__":
    main()
