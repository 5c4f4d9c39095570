"""Score trained DDPG policies with jaxpole.evaluate (Table-3 plants, 20 s from the
hanging pole) under the sensing settings of `jaxpole.rl.evaluation`: "none" (exact),
"lab" (encoder quantisation + small noise), "paper" (variance 0.01 on every state),
"paper_ekf" (that noise, the EKF on the nominal plant in front), or a numeric
variance (``--filter`` puts the EKF in front of any noisy setting).

    .venv/bin/python train/evaluate_policy.py --dir jaxpole/policies \
        [--sensing none lab paper] [--n 1000] [--json out.json]
    .venv/bin/python train/evaluate_policy.py --swingup RUN/policy_seed0/swingup \
        --balance RUN2/policy_seed0/balance --sensing 0.001
    .venv/bin/python train/evaluate_policy.py --balance P --only-balance   # from
        upright-ish states theta0 in (-0.17, 0.17), theta_dot0 in (-1, 1)
    .venv/bin/python train/evaluate_policy.py --dir jaxpole/policies --filter \
        --sensing lab paper   # the policies behind the EKF on the nominal plant
"""

from jaxpole.parallel import use_all_cpu_cores

use_all_cpu_cores()

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from jaxpole.controllers.observer import make_filtered  # noqa: E402
from jaxpole.evaluate import evaluate, summarize  # noqa: E402
from jaxpole.params import nominal, sample_params  # noqa: E402
from jaxpole.plant import paper_sensor_noise  # noqa: E402
from jaxpole.rl.evaluation import SETTINGS, controller_for, realism_for  # noqa: E402
from jaxpole.rl.policy import controller_from_files, make_composite  # noqa: E402
from jaxpole.rl.validation import BALANCE_STARTS  # noqa: E402


def _realism(name):
    if name in SETTINGS:
        return realism_for(name)
    v = float(name)
    return paper_sensor_noise(v) if v > 0 else None


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir")
    ap.add_argument("--swingup")
    ap.add_argument("--balance")
    ap.add_argument("--sensing", nargs="+", default=list(SETTINGS))
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=123)
    ap.add_argument("--latch", action="store_true")
    ap.add_argument("--only-balance", action="store_true")
    ap.add_argument("--only-swingup", action="store_true")
    ap.add_argument("--filter", action="store_true",
                    help="put jaxpole.controllers.make_filtered (nominal model, told "
                         "the setting's sensors) in front of the policies")
    ap.add_argument("--json")
    a = ap.parse_args()
    if a.dir:
        a.swingup = a.swingup or os.path.join(a.dir, "swingup")
        a.balance = a.balance or os.path.join(a.dir, "balance")
    # same plants/keys as jaxpole.rl.evaluation.evaluate_pair for the composite
    kp, ke = jax.random.split(jax.random.key(a.seed))
    plants = sample_params(kp, n=a.n)
    states0 = None
    if a.only_balance:
        ctrl = controller_from_files(a.balance)
        u = jax.random.uniform(jax.random.key(a.seed + 1), (a.n, 4), minval=-1,
                               maxval=1)
        states0 = u * jnp.array(BALANCE_STARTS)
    elif a.only_swingup:
        ctrl = controller_from_files(a.swingup)
    else:
        ctrl = make_composite(controller_from_files(a.swingup),
                              controller_from_files(a.balance), latch=a.latch)
    clean = [name for name in a.sensing if _realism(name) is None]
    if a.filter and clean:  # before anything is compiled
        ap.error(f"--filter needs noisy sensing, not {clean}")
    out = {}
    for name in a.sensing:
        realism = _realism(name)
        run = controller_for(name, ctrl) if name in SETTINGS else ctrl
        if a.filter and name != "paper_ekf":
            run = make_filtered(ctrl, nominal(), realism)
        m = evaluate(run, plants, ke, states0=states0, realism=realism, shard=True)
        s = summarize(m)
        out[name] = s
        print(f"sensing {name}: success {s['success_rate']:.3f} "
              f"failures {s['failure_counts']}", flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=2, default=float)


if __name__ == "__main__":
    main()
