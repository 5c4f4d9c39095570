"""``python -m jaxpole.rl.pair_cli SEED OUT``: train a recipe's pair from the shell.

Trains the pair (`jaxpole.rl.pair.train_pair`), copies both exported actors to
``OUT/policy/`` and scores them into ``OUT/policy/evaluation.json``. Every argument
is checked before training; a user error is one line on stderr, exit status 2.
"""

from __future__ import annotations

import json
import os

from jaxpole.rl import recipes
from jaxpole.rl.pair import TASKS, time_to_95, train_pair

MAX_SCORING_PLANTS = 100_000


def main(argv=None) -> int:
    """``python -m jaxpole.rl.pair_cli SEED OUT [--recipe NAME] [--n 1000] [--resume]``:
    train the recipe's pair (`train_pair`; ``--resume`` continues an interrupted
    one), copy both actors to ``OUT/policy/`` and score them (none/lab/paper
    sensing, paper + EKF; the plant at `jaxpole.plant.SCORING_STEP`) into
    ``OUT/policy/evaluation.json``. A user error is one line on
    stderr, exit status 2 (`jaxpole.cli.run_reporting`; ``--debug`` adds its
    traceback and the libraries' logs)."""
    import sys

    from jaxpole.cli import OneLineParser, debug_requested, run_reporting, seed
    from jaxpole.parallel import use_all_cpu_cores

    # every core a device, as in `jaxpole` (cli.main): the scores are those of
    # the same batch split (the training's bits do not depend on it)
    use_all_cpu_cores()

    argv = list(sys.argv[1:] if argv is None else argv)
    debug = debug_requested(argv)
    argv = [x for x in argv if x != "--debug"]
    ap = OneLineParser(prog="python -m jaxpole.rl.pair_cli")
    ap.add_argument("seed", type=seed)
    ap.add_argument("out")
    ap.add_argument("--recipe", "--budget", dest="recipe", choices=recipes.NAMES,
                    default=recipes.DEFAULT,
                    help=f"a recipe of jaxpole.rl.recipes (default {recipes.DEFAULT})")
    ap.add_argument("--n", type=int, default=1000,
                    help="plants to score on (0: skip scoring)")
    ap.add_argument("--validate", type=int, default=0, metavar="PLANTS",
                    help="score the swing-up run's composite on PLANTS validation "
                         "plants (lab sensing) after every chunk, into its curves "
                         "(0: no validation)")
    again = ap.add_mutually_exclusive_group()
    again.add_argument("--overwrite", action="store_true",
                       help="delete the pair in OUT and start afresh")
    again.add_argument("--resume", action="store_true",
                       help="continue the interrupted pair in OUT exactly")
    ap.add_argument("--debug", action="store_true",
                    help="show the traceback of a user error")
    a = ap.parse_args(argv)
    if not 0 <= a.n <= MAX_SCORING_PLANTS:
        ap.error(f"--n {a.n} is invalid: must be in [0, {MAX_SCORING_PLANTS}]")
    if not 0 <= a.validate <= MAX_SCORING_PLANTS:
        ap.error(f"--validate {a.validate} is invalid: must be in "
                 f"[0, {MAX_SCORING_PLANTS}]")
    return run_reporting(ap.prog, lambda: _main(a), debug=debug, args=a)


def _main(a) -> int:
    from jaxpole.cache import enable_compilation_cache
    from jaxpole.files import atomic_write_bytes, write_json
    from jaxpole.rl.driver import Validation

    enable_compilation_cache()
    validation = Validation(a.validate, "lab") if a.validate else None
    info = train_pair(a.seed, a.out, recipe=a.recipe, overwrite=a.overwrite,
                      resume=a.resume, validation=validation)
    pol = os.path.join(a.out, "policy")
    for task in TASKS:
        for ext in (".npz", ".json"):
            with open(info[task] + ext, "rb") as f:
                atomic_write_bytes(os.path.join(pol, task + ext), f.read())
    summary = {"seed": a.seed, "recipe": recipes.get(a.recipe).name,
               "wall_s": info["wall_s"],
               "total_s": info["total_s"], "lag": info["lag"]}
    if validation is not None:
        summary["time_to_95_s"] = time_to_95(info)
    if a.n:
        from jaxpole.plant import SCORING_STEP
        from jaxpole.rl.evaluation import evaluate_pair

        res = evaluate_pair(os.path.join(pol, "swingup"),
                            os.path.join(pol, "balance"), n=a.n)
        summary["scoring_step_s"] = SCORING_STEP
        summary["success"] = {k: v["success_rate"] for k, v in res.items()}
        summary["failures"] = {k: v["failure_counts"] for k, v in res.items()}
    write_json(os.path.join(pol, "evaluation.json"), summary)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
