"""``jaxpole train ...``: parse the command line and hand it to the driver.

    jaxpole train --task balance --set iterations=2000 --out runs/b
    jaxpole train --task swingup --balancer runs/b/policy_seed0/balance --out runs/su
    jaxpole train --recipe paper --task balance --out runs/pb  # Table 2 as written
    jaxpole train --config cfg.json --seed 0 --out runs/su0
    jaxpole train ... --seeds 0 1 2 3 4 --out runs/su       # seeds side by side
    jaxpole train ... --out runs/su --resume                 # continue that run

The config is the ``--task`` agent's of the recipe ``--recipe`` (a name in
`jaxpole.rl.recipes`, default `jaxpole.rl.recipes.DEFAULT`), then the fields of
``--config``, then ``--set FIELD=VALUE`` (a `TrainConfig` field, ``env.FIELD`` an
`EnvConfig` one, to a JSON value; a bare word is a string). ``--balancer PREFIX``
(an exported balancing actor, read here, once) is the swing-up run's hand-over;
a recipe that trains its swing-up agent behind a balancer needs one (``none``:
train it alone). Everything else — output files,
checkpoints, resume rules, progress — is `jaxpole.rl.driver.run_training`'s.
Bad input raises ``ValueError`` with one line naming the option; `jaxpole.cli`
prints it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

DESCRIPTION = "train the paper's DDPG agents (swing-up or balance) in parallel envs"


def _parse_value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _read_json(path: str) -> dict:
    try:
        with open(path) as f:
            d = json.load(f)
    except json.JSONDecodeError as err:
        raise ValueError(f"--config {path!r} is not valid JSON: {err}") from None
    except OSError as err:
        raise ValueError(f"--config {path!r} cannot be read: {err.strerror}") from None
    if not isinstance(d, dict):
        raise ValueError(f"--config {path!r} must hold a JSON object of TrainConfig "
                         "fields")
    return d


def build_config(args):
    """The `TrainConfig` of ``--recipe``, ``--task``, ``--config`` and ``--set``
    (module docstring): the recipe's agent ``--task`` (else the ``--config``
    file's ``task``, else ``"swingup"``), then the file's fields, then ``--set``."""
    from jaxpole.rl import recipes
    from jaxpole.rl.config import TrainConfig

    loaded = _read_json(args.config) if args.config else {}
    task = args.task or loaded.get("task") or "swingup"
    if task not in recipes.TASKS:
        raise ValueError(f"--config {args.config!r}: task = {task!r} is invalid: "
                         f"must be one of {recipes.TASKS}")
    base = recipes.get(args.recipe).config(task).to_dict()
    if args.config:
        base.update({k: v for k, v in loaded.items() if k != "env"})
        if isinstance(loaded.get("env"), dict):
            base["env"] = dict(base["env"], **loaded["env"])
        elif "env" in loaded:
            base["env"] = loaded["env"]
    base["task"] = task
    for item in args.set or []:
        if "=" not in item:
            raise ValueError(f"--set expects FIELD=VALUE, got {item!r}")
        name, value = item.split("=", 1)
        path = name.strip().split(".")
        target = base
        for part in path[:-1]:
            if not isinstance(target.get(part), dict):
                target[part] = {} if target.get(part) is None else target[part]
            if not isinstance(target[part], dict):
                raise ValueError(f"--set {name}: {part!r} is not a group of fields")
            target = target[part]
        target[path[-1]] = _parse_value(value)
    try:
        return TrainConfig.from_dict(base)
    except TypeError as err:  # e.g. a dict where a number belongs
        raise ValueError(f"--set/--config: {err}") from None


def build_balancer(args, config):
    """``(Balancer or None, source)`` of ``--balancer`` for ``config``: the exported
    actor at the prefix, read once here (``source`` the prefix, for the run's
    records). A recipe whose swing-up agent trains behind a balancer needs
    ``--balancer`` (``none``: alone); the balance agent takes none."""
    from jaxpole.rl import recipes
    from jaxpole.rl.envs import load_balancer

    given = args.balancer
    if given is None and config.task == "swingup" and recipes.get(
            args.recipe).pair()["handover"]:
        raise ValueError(
            f"--balancer: recipe {args.recipe!r} trains the swing-up agent behind a "
            "balancer: pass --balancer PREFIX (an exported balancing actor, e.g. "
            "jaxpole/policies/balance), --balancer none to train it alone, or train "
            "both with python -m jaxpole.rl.pair_cli")
    if given is None or given == "none":
        return None, None
    if config.task != "swingup":
        raise ValueError(f"--balancer {given!r}: only the swing-up agent hands over "
                         f"to a balancer (--task is {config.task!r})")
    return load_balancer(given), os.path.abspath(given)


def _main(args) -> int:
    from jaxpole.rl.driver import Validation, check_seeds, run_training

    config = build_config(args)
    seeds = args.seeds if args.seeds else [0 if args.seed is None else args.seed]
    command = args.command or "jaxpole train " + " ".join(sys.argv[2:])
    validation = None
    if args.validate:
        if args.validate_from < 0:
            raise ValueError(f"--validate-from {args.validate_from} is invalid: must "
                             "be an iteration >= 0")
        validation = Validation(plants=args.validate, sensing=args.validation_sensing,
                                keep_best=args.keep_best, start=args.validate_from)
    elif args.keep_best:
        raise ValueError("--keep-best needs --validate N (the plants to score on)")
    check_seeds(seeds)
    balancer, source = build_balancer(args, config)  # the path, read here once
    run_training(config, seeds, args.out, resume=args.resume, overwrite=args.overwrite,
                 checkpoint_every=args.checkpoint_every, progress=not args.quiet,
                 command=command, validation=validation, balancer=balancer,
                 balancer_source=source)
    print(args.out)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("train", help=DESCRIPTION, description=DESCRIPTION)
    from jaxpole.rl import recipes

    p.add_argument("--recipe", choices=recipes.NAMES, default=recipes.DEFAULT,
                   help="start from this recipe's --task agent (jaxpole.rl.recipes; "
                   f"default {recipes.DEFAULT}, the shipped pair's; paper: Table 2 "
                   "as written)")
    p.add_argument("--config", help="JSON file of TrainConfig fields")
    p.add_argument("--task", choices=recipes.TASKS, default=None,
                   help="which agent (default: the --config file's, else swingup)")
    p.add_argument("--balancer", metavar="PREFIX", default=None,
                   help="the swing-up run's hand-over balancer: an exported "
                   "balancing actor (PREFIX.npz/.json), or none")
    p.add_argument("--set", action="append", metavar="FIELD=VALUE",
                   help="override a config field (JSON value; env.FIELD for the "
                   "environment's)")
    seeds = p.add_mutually_exclusive_group()
    seeds.add_argument("--seed", type=int, default=None, help="the run's seed "
                       "(default 0)")
    seeds.add_argument("--seeds", type=int, nargs="+",
                       help="several seeds, side by side (instead of --seed)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its newest intact checkpoint")
    p.add_argument("--overwrite", action="store_true",
                   help="delete the run in --out and start afresh")
    p.add_argument("--checkpoint-every", type=int, default=1, metavar="CHUNKS")
    p.add_argument("--validate", type=int, default=0, metavar="PLANTS",
                   help="score the greedy actor on PLANTS validation plants after "
                   "every chunk (curves)")
    p.add_argument("--validation-sensing", choices=("none", "lab", "paper_ekf"),
                   default="none")
    p.add_argument("--validate-from", type=int, default=0, metavar="ITERATION",
                   help="validate only chunks ending at or after ITERATION")
    p.add_argument("--keep-best", action="store_true",
                   help="also export the best-validated actor as <task>_best")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--command", default=None, help=argparse.SUPPRESS)
    p.set_defaults(func=_main)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="jaxpole")
    register(parser.add_subparsers())
    args = parser.parse_args(["train", *(sys.argv[1:] if argv is None else argv)])
    return args.func(args)
