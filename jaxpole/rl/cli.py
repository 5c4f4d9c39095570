"""``jaxpole train ...``: parse the command line and hand it to the driver.

    jaxpole train --task balance --set iterations=2000 --out runs/b
    jaxpole train --config cfg.json --seed 0 --out runs/su0
    jaxpole train --recipe swingup --set env.handover=runs/b/policy_seed0/balance \
        --out runs/su
    jaxpole train ... --seeds 0 1 2 3 4 --out runs/su       # vmapped seeds
    jaxpole train ... --out runs/su --resume                 # continue that run

``--set FIELD=VALUE`` sets a `TrainConfig` field (``env.FIELD`` an `EnvConfig` one)
to a JSON value (a bare word is a string). Everything else — output files,
checkpoints, resume rules, progress — is `jaxpole.rl.driver.run_training`'s.
Bad input raises ``ValueError`` with one line naming the option; `jaxpole.cli`
prints it.
"""

from __future__ import annotations

import argparse
import json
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
    """The `TrainConfig` of ``--recipe``/``--preset``, ``--config``, ``--task`` and
    ``--set`` (applied in that order)."""
    from jaxpole.rl.config import TrainConfig, paper_config

    if args.recipe:
        from jaxpole.rl.pair import pair_configs

        base = pair_configs()[args.recipe].to_dict()
    elif args.preset == "paper":
        base = paper_config().to_dict()
    else:
        base = TrainConfig().to_dict()
    if args.config:
        loaded = _read_json(args.config)
        base.update({k: v for k, v in loaded.items() if k != "env"})
        if isinstance(loaded.get("env"), dict):
            base["env"] = dict(base["env"], **loaded["env"])
        elif "env" in loaded:
            base["env"] = loaded["env"]
    if args.task:
        base["task"] = args.task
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


def _main(args) -> int:
    from jaxpole.rl.driver import Validation, run_training

    config = build_config(args)
    seeds = args.seeds if args.seeds else [args.seed]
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
    run_training(config, seeds, args.out, resume=args.resume, overwrite=args.overwrite,
                 checkpoint_every=args.checkpoint_every, progress=not args.quiet,
                 command=command, validation=validation)
    print(args.out)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("train", help=DESCRIPTION, description=DESCRIPTION)
    source = p.add_mutually_exclusive_group()
    source.add_argument("--recipe", choices=("swingup", "balance"),
                        help="start from the shipped recipe's agent (jaxpole.rl.pair)")
    source.add_argument("--preset", choices=("paper",), default=None,
                        help="start from paper_config (Table 2; also the default)")
    p.add_argument("--config", help="JSON file of TrainConfig fields")
    p.add_argument("--task", choices=("swingup", "balance"), default=None)
    p.add_argument("--set", action="append", metavar="FIELD=VALUE",
                   help="override a config field (JSON value; env.FIELD for the "
                   "environment's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seeds", type=int, nargs="+", help="several seeds, vmapped")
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
