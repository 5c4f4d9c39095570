"""Score the MPC (`jaxpole.controllers.make_mpc`, nominal model) on Table 3 plants.

    python eval/mpc_score.py --n 200                # lab sensing
    python eval/mpc_score.py --n 200 --ekf          # paper noise behind the EKF
    python eval/mpc_score.py --n 200 --week2        # the week-2 rig, lab sensing

The plants are `sample_params(PRNGKey(--seed), n)` (``--week2``: the week-2 plant of
`jaxpole.experiments.scenario` for every trial, its trials' initial states), the
episodes key `--key`, 20 s from the hanging pole with the plant integrated at the
scoring step (1 ms). ``--devices N`` shards the batch over N CPU devices. Prints the
summary (success, its Wilson 95 % interval, failure counts) and the run's wall and
CPU seconds (compile apart) as JSON.
"""

import argparse
import time

from jaxpole.parallel import use_all_cpu_cores


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python eval/mpc_score.py")
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--seed", type=int, default=123)
    ap.add_argument("--key", type=int, default=0)
    ap.add_argument("--ekf", action="store_true",
                    help="paper noise, the EKF on the nominal plant in front")
    ap.add_argument("--week2", action="store_true",
                    help="the week-2 plant (friction grown), no re-identification")
    ap.add_argument("--devices", type=int, default=1,
                    help="CPU devices to shard the batch over (default 1)")
    a = ap.parse_args(argv)
    use_all_cpu_cores(a.devices)

    import jax

    from jaxpole import nominal, sample_params, summarize
    from jaxpole.controllers import make_filtered, make_mpc
    from jaxpole.evaluate import compile_evaluation
    from jaxpole.experiments import scenario
    from jaxpole.experiments.scoring import scoring_substeps
    from jaxpole.files import dumps
    from jaxpole.plant import lab_sensing, paper_sensor_noise

    ctrl = make_mpc(nominal())
    realism = paper_sensor_noise() if a.ekf else lab_sensing()
    if a.ekf:
        ctrl = make_filtered(ctrl, nominal(), realism)
    states0 = None
    if a.week2:
        t = scenario.trials(scenario.week2_plant(), a.n, jax.random.PRNGKey(a.seed))
        plants, states0 = t.params, t.states0
    else:
        plants = sample_params(jax.random.PRNGKey(a.seed), n=a.n)
    shard = a.devices > 1 and a.n % jax.local_device_count() == 0
    t0 = time.perf_counter()
    run = compile_evaluation(ctrl, plants, jax.random.PRNGKey(a.key), states0=states0,
                             substeps=scoring_substeps(), realism=realism,
                             shard=shard)
    compile_s = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    metrics = jax.block_until_ready(run())
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    s = summarize(metrics)
    print(dumps({k: s[k] for k in ("success_rate", "success_ci95", "failure_counts")}
                | {"n": a.n, "ekf": a.ekf, "week2": a.week2,
                   "devices": jax.local_device_count(), "compile_s": compile_s,
                   "run_wall_s": wall, "run_cpu_s": cpu}))


if __name__ == "__main__":
    main()
