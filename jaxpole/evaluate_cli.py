"""``jaxpole evaluate``: score a controller on a batch of Table-3 plants.

    jaxpole evaluate --n 4096 --build exact            # model-based, each plant's own
    jaxpole evaluate --n 4096 --build nominal --noise  # nominal model, sensor noise
    jaxpole evaluate --noise --filter                  # behind the EKF (own model)
    jaxpole evaluate --policy builtin:shipped --noise --filter # the shipped pair
    jaxpole evaluate --policy runs/pair0 --json s.json # a pair trained by jaxpole
    jaxpole evaluate --controller mpc --noise --filter # MPC, nominal model, EKF

The controller is the model-based one (default; ``--build``, ``--f-max``, ... shape
it) or a trained DDPG pair (``--policy DIR``, loaded with `jaxpole.rl.load_policy`).
``builtin:shipped`` always names the pair in jaxpole/policies; the bare name
``shipped`` does too, unless a file or folder named ``shipped`` is in the current
directory: then it is refused as ambiguous (write ``builtin:shipped`` or
``./shipped``). The loaded pair (its folder and each actor's task, seed, iteration
and command) is printed on stderr and written to the JSON as ``policy_loaded``.
Plants are sampled from Table 3 (``--seed``); each episode starts hanging, lasts
``--duration`` (20 s), sensors at dt = 0.01 s, the plant at the study's scoring step
(`jaxpole.experiments.scoring.SCORING_STEP`, 1 ms) with exact stick-slip friction;
success is
`jaxpole.evaluate`'s. ``--noise``: the paper's sensor noise (variance 0.01);
``--filter``: the controller acts on an extended Kalman filter's estimate (model: the
controller's own for the model-based one, the nominal plant for a policy).

Prints a table (success with its 95 % Wilson interval, the count of every failure
code, time to upright median and 90th percentile, max |x|); ``--json FILE`` writes
the `jaxpole.evaluate.summarize` dict and the settings as JSON (``-``: stdout instead
of the table; NaN and infinity are written as null). Every option is checked before
any work; compilation is announced on stderr with the time it took.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

from jaxpole.cli import (
    UsageError,
    check_memory,
    check_output_file,
    finite_float,
    positive_int,
    seed,
)
from jaxpole.plant import SAMPLE_PERIOD

DT = SAMPLE_PERIOD  # [s]
FORCE_LIMIT = 6.0  # [N], the actuator bound of the Table-3 plants
_MODEL_OPTIONS = {"build": "--build", "f_max": "--f-max",
                  "no_barriers": "--no-barriers", "no_friction_ff": "--no-friction-ff",
                  "latch": "--latch"}


def _log(message: str, end: str = "\n") -> None:
    print(message, file=sys.stderr, end=end, flush=True)


def model_based_controller(plants, *, build: str = "exact", noise: bool = False,
                           filtered: bool = False, **controller_kwargs):
    """The model-based controller of ``run_model_based`` and whether it is batched.

    Returns ``(controller, realism, batched_controller)``.
    """
    from jaxpole.controllers import make_filtered, model_based_from_params
    from jaxpole.controllers.observer import NOMINAL_MODEL, OWN_MODEL
    from jaxpole.params import CartPoleParams
    from jaxpole.plant import paper_sensor_noise

    if build not in ("exact", "nominal"):
        raise ValueError(f"build must be 'exact' or 'nominal', got {build!r}")
    if filtered and not noise:
        raise ValueError("filtered=True needs noise=True: with exact sensing there is "
                         "nothing to filter")
    model = plants if build == "exact" else CartPoleParams()
    ctrl = model_based_from_params(model, **controller_kwargs)
    realism = paper_sensor_noise() if noise else None
    if filtered:  # the exact build's model is each plant's own
        settings = OWN_MODEL if build == "exact" else NOMINAL_MODEL
        ctrl = make_filtered(ctrl, model, realism, **settings)
    return ctrl, realism, build == "exact"


def run_model_based(plants, *, build: str = "exact", noise: bool = False, seed: int = 0,
                    duration: float = 20.0, dt: float = DT, shard: bool = True,
                    filtered: bool = False, **controller_kwargs):
    """Evaluate the model-based controller on ``plants`` (a ``(B,)`` batch).

    ``build="exact"``: one controller per plant from its own parameters;
    ``"nominal"``: one controller from the nominal Table-3 plant for all (mismatch).
    ``noise``: the paper's sensor noise (variance 0.01 on every state).
    ``filtered``: the controller acts on the estimate of an extended Kalman filter
    (`jaxpole.controllers.make_filtered`) on the same model as the controller (each
    plant's, or the nominal one), told of the paper's noise; needs ``noise``.
    Returns ``(EpisodeMetrics, seconds)`` (wall time of the evaluation incl. compile).
    """
    import jax

    from jaxpole.evaluate import evaluate

    ctrl, realism, batched = model_based_controller(
        plants, build=build, noise=noise, filtered=filtered, **controller_kwargs)
    shard = shard and plants.batch_shape[0] % jax.local_device_count() == 0
    t0 = time.perf_counter()
    metrics = evaluate(
        ctrl, plants, jax.random.PRNGKey(seed), duration=duration, dt=dt,
        realism=realism, batched_controller=batched, shard=shard,
    )
    jax.block_until_ready(metrics)
    return metrics, time.perf_counter() - t0


def mpc_controller(*, noise: bool = False, filtered: bool = False):
    """`jaxpole.controllers.make_mpc` on the nominal plant: ``(controller, realism)``;
    ``filtered``: behind the EKF on the nominal plant told of the paper's noise."""
    from jaxpole.controllers import make_filtered, make_mpc
    from jaxpole.params import nominal
    from jaxpole.plant import paper_sensor_noise

    realism = paper_sensor_noise() if noise else None
    ctrl = make_mpc(nominal())
    if filtered:
        ctrl = make_filtered(ctrl, nominal(), realism)
    return ctrl, realism


BUILTIN_PREFIX = "builtin:"
BUILTIN_NAMES = ("shipped",)  # builtin:shipped: the pair in jaxpole/policies


def resolve_policy(name: str) -> str | None:
    """The folder ``--policy name`` names: None for the built-in pair
    (``builtin:shipped``, or a bare ``shipped`` when no file or folder of that name
    is in the current directory), else ``name`` itself. UsageError for an unknown
    built-in name and for the ambiguous bare ``shipped``."""
    if name.startswith(BUILTIN_PREFIX):
        which = name[len(BUILTIN_PREFIX):]
        if which not in BUILTIN_NAMES:
            raise UsageError(
                f"--policy {name!r}: no built-in pair {which!r}; allowed: "
                + ", ".join(BUILTIN_PREFIX + n for n in BUILTIN_NAMES)
                + " or a directory written by `python -m jaxpole.rl.pair_cli` / "
                "`jaxpole train`")
        return None
    if name in BUILTIN_NAMES:
        if os.path.lexists(name):
            raise UsageError(
                f"--policy {name!r} is ambiguous: ./{name} exists here; allowed: "
                f"--policy {BUILTIN_PREFIX}{name} for the built-in pair or --policy "
                f"./{name} for that folder")
        return None
    return name


def policy_info(name: str) -> dict:
    """What ``--policy name`` loads, for the report: the name given, the folder, and
    each actor's ``task``, ``seed``, ``iteration`` and ``command`` from its metadata
    (None where absent or unreadable)."""
    from jaxpole.rl.policy import SHIPPED

    where = resolve_policy(name)
    folder = os.path.abspath(SHIPPED if where is None else where)
    info: dict = {"given": name, "builtin": where is None, "path": folder}
    for part in ("swingup", "balance"):
        try:
            with open(os.path.join(folder, part + ".json")) as fh:
                meta = json.load(fh)
        except (OSError, ValueError):
            meta = {}
        meta = meta if isinstance(meta, dict) else {}
        info[part] = {k: meta.get(k) for k in ("task", "seed", "iteration", "command")}
    return info


def describe_policy(info: dict) -> str:
    """``policy_info`` as one line for stderr."""
    parts = []
    for part in ("swingup", "balance"):
        m = info[part]
        parts.append(f"{part} (task {m['task']}, seed {m['seed']}, iteration "
                     f"{m['iteration']})")
    kind = "the built-in pair" if info["builtin"] else "the pair"
    return f"policy {info['given']!r}: {kind} in {info['path']}: " + ", ".join(parts)


def policy_controller(path: str, *, noise: bool = False, filtered: bool = False):
    """A trained pair as a controller: ``(controller, realism)``.

    ``path``: a directory `jaxpole.rl.load_policy` reads, or a built-in name
    (`resolve_policy`: ``builtin:shipped``, or ``shipped`` when unambiguous).
    ``filtered``: behind the EKF on the nominal plant told of the paper's noise.
    """
    from jaxpole.plant import paper_sensor_noise
    from jaxpole.rl import load_policy

    if filtered and not noise:
        raise ValueError("filtered=True needs noise=True: with exact sensing there is "
                         "nothing to filter")
    realism = paper_sensor_noise() if noise else None
    where = resolve_policy(path)
    try:
        ctrl = load_policy(where, sensors=realism if filtered else None)
    except (OSError, ValueError, KeyError) as err:
        detail = err.strerror if isinstance(err, OSError) and err.strerror else err
        raise UsageError(
            f"--policy {path!r} cannot be loaded ({_flat(detail)}); allowed: "
            "'builtin:shipped' or a directory written by "
            "`python -m jaxpole.rl.pair_cli` or `jaxpole train`"
        ) from err
    return ctrl, realism


def _flat(text) -> str:
    return " ".join(str(text).split())


# ---------------------------------------------------------------------------------
# checks before any work
# ---------------------------------------------------------------------------------


def check_args(args) -> None:
    """Every input checked (UsageError naming the option) before anything runs."""
    from jaxpole.evaluate import HOLD_TIME, rollout_bytes

    if getattr(args, "controller", "model_based") == "mpc":
        given = (["--policy"] if args.policy is not None else []) + [
            flag for name, flag in _MODEL_OPTIONS.items()
            if getattr(args, name) not in (None, False)]
        if given:
            raise UsageError(
                f"{given[0]} cannot be used with --controller mpc; allowed: "
                "--controller mpc with --noise, --filter and the common options")
    if args.policy is not None:
        given = [flag for name, flag in _MODEL_OPTIONS.items()
                 if getattr(args, name) not in (None, False)]
        if given:
            raise UsageError(
                f"{given[0]} shapes the model-based controller and cannot be used with "
                f"--policy {args.policy!r}; allowed: one or the other"
            )
        if resolve_policy(args.policy) is not None and not _policy_exists(
                args.policy):
            raise UsageError(
                f"--policy {args.policy!r}: no such directory or file prefix; allowed: "
                "'builtin:shipped' or what `python -m jaxpole.rl.pair_cli` / `jaxpole "
                "train` wrote"
            )
    if args.f_max is not None and args.f_max > FORCE_LIMIT:
        raise UsageError(
            f"--f-max {args.f_max} is above the force bound {FORCE_LIMIT} N of the "
            f"Table-3 plants; allowed: 0 < F_max <= {FORCE_LIMIT}"
        )
    if args.filter and not args.noise:
        raise UsageError(
            "--filter needs --noise: with exact sensing there is nothing to filter"
        )
    if args.duration < HOLD_TIME:
        raise UsageError(
            f"--duration {args.duration} is too short: allowed: >= {HOLD_TIME} s (the "
            "success window)"
        )
    n_steps = round(args.duration / DT)
    if not math.isclose(n_steps * DT, args.duration, rel_tol=1e-9):
        raise UsageError(
            f"--duration {args.duration} is not a whole number of steps of {DT} s"
        )
    per_episode = rollout_bytes(1, n_steps) + 9 * 8 * 4  # + plants, keys, controller
    check_memory("--n", args.n, args.n * per_episode, per_unit=per_episode)
    if args.json not in (None, "-"):
        check_output_file("--json", args.json)


def _policy_exists(path: str) -> bool:
    if os.path.isdir(path) or os.path.isfile(path):
        return True
    folder, stem = os.path.split(path)
    folder = folder or "."
    return os.path.isdir(folder) and any(
        name.startswith(stem) for name in os.listdir(folder))


# ---------------------------------------------------------------------------------
# output
# ---------------------------------------------------------------------------------


def json_safe(value):
    """``value`` with every non-finite float replaced by None (valid JSON):
    `jaxpole.files.json_safe`."""
    from jaxpole.files import json_safe as safe

    return safe(value)


def _num(v, unit: str, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{digits}g} {unit}".rstrip()


def format_table(out: dict) -> str:
    """The summary dict of `_main` as a small text table."""
    n = out["n"]
    k = out["failure_counts"]["success"]
    lo, hi = out["success_ci95"]
    rate = out["success_rate"]
    lines = [
        f"controller   {out['controller']}",
        f"plants       {n} from Table 3 (seed {out['plants_seed']}), "
        f"{out['duration']:g} s from hanging, noise {'on' if out['noise'] else 'off'}"
        f", filter {'on' if out['filtered'] else 'off'}",
        "",
        f"success      {k} / {n} = {100 * rate:.1f} %   "
        f"(95 % CI {100 * lo:.1f} - {100 * hi:.1f} %, Wilson)"
        if n else "success      -",
        "",
        "failure code            count",
    ]
    for name, count in out["failure_counts"].items():
        lines.append(f"  {name:<20s} {count:>6d}")
    t = out["time_to_upright"]
    x = out["max_abs_x"]
    lines += [
        "",
        f"time to upright   median {_num(t['p50'], 's')}, p90 {_num(t['p90'], 's')} "
        f"({out['n_reached']} of {n} reached upright)",
        f"max |x|           median {_num(x['p50'], 'm')}, p90 {_num(x['p90'], 'm')}, "
        f"max {_num(x['max'], 'm')}",
        f"wall time         compile {out['compile_seconds']:.1f} s, run "
        f"{out['run_seconds']:.1f} s on {len(out['devices'])} device(s)",
    ]
    return "\n".join(lines)


def _write_json(path: str, text: str) -> None:
    from jaxpole.files import atomic_write_text

    atomic_write_text(path, text + "\n")


def _main(args) -> int:
    check_args(args)
    import jax

    from jaxpole.evaluate import compile_evaluation, summarize
    from jaxpole.experiments.scoring import scoring_substeps
    from jaxpole.params import sample_params

    plants = sample_params(jax.random.PRNGKey(args.seed), n=args.n)
    if args.controller == "mpc":
        ctrl, realism = mpc_controller(noise=args.noise, filtered=args.filter)
        batched = False
        settings = dict(controller="mpc (nominal model)")
    elif args.policy is None:
        kwargs = dict(f_max=2.0 if args.f_max is None else args.f_max,
                      barriers=not args.no_barriers,
                      friction_compensation=not args.no_friction_ff, latch=args.latch)
        build = args.build or "exact"
        ctrl, realism, batched = model_based_controller(
            plants, build=build, noise=args.noise, filtered=args.filter, **kwargs)
        settings = dict(controller=f"model_based ({build} build)", build=build,
                        **kwargs)
    else:
        ctrl, realism = policy_controller(args.policy, noise=args.noise,
                                          filtered=args.filter)
        batched = False
        loaded = policy_info(args.policy)
        _log(f"jaxpole evaluate: {describe_policy(loaded)}")
        settings = dict(controller=f"policy {args.policy}", policy=args.policy,
                        policy_loaded=loaded)
    shard = args.n % jax.local_device_count() == 0
    _log(f"jaxpole evaluate: compiling {args.n} episodes of {args.duration:g} s ...",
         end=" ")
    t0 = time.perf_counter()
    run = compile_evaluation(ctrl, plants, jax.random.PRNGKey(args.key),
                             duration=args.duration, dt=DT, realism=realism,
                             batched_controller=batched, shard=shard,
                             substeps=scoring_substeps())
    t_compile = time.perf_counter() - t0
    _log(f"{t_compile:.1f} s; running ...", end=" ")
    t0 = time.perf_counter()
    metrics = jax.block_until_ready(run())
    t_run = time.perf_counter() - t0
    _log(f"{t_run:.1f} s")
    out = dict(summarize(metrics), **settings, noise=args.noise, filtered=args.filter,
               plants_seed=args.seed, key=args.key, duration=args.duration,
               compile_seconds=t_compile, run_seconds=t_run,
               seconds=t_compile + t_run,
               devices=[str(d) for d in jax.local_devices()])
    text = json.dumps(json_safe(out), indent=1, allow_nan=False)
    if args.json == "-":
        print(text)
    else:
        print(format_table(out))
        if args.json:
            _write_json(args.json, text)
    return 0


def register(subparsers) -> None:
    """Add the ``evaluate`` sub-command (see the module docstring)."""
    p = subparsers.add_parser(
        "evaluate", help="score a controller (model-based or a trained policy) on "
                         "Table-3 plants",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--n", type=positive_int, default=4096,
                   help="number of plants (4096)")
    p.add_argument("--seed", type=seed, default=42, help="plant sample seed (42)")
    p.add_argument("--key", type=seed, default=0, help="episode PRNG seed (0)")
    p.add_argument("--controller", choices=("model_based", "mpc"),
                   default="model_based",
                   help="model_based (default) or mpc: jaxpole.controllers.make_mpc "
                        "on the nominal plant (behind the EKF on it with --filter)")
    p.add_argument("--policy", metavar="DIR", default=None,
                   help="score a trained DDPG pair instead of the model-based "
                        "controller ('builtin:shipped': jaxpole/policies; the bare "
                        "'shipped' too unless ./shipped exists)")
    p.add_argument("--build", choices=("exact", "nominal"), default=None,
                   help="model-based: controller from each plant's exact parameters "
                        "(default), or from the nominal plant (mismatch)")
    p.add_argument("--noise", action="store_true",
                   help="paper sensor noise (variance 0.01 on every state)")
    p.add_argument("--filter", action="store_true",
                   help="act on an EKF's estimate (model-based: its own model; "
                        "policy: the nominal plant); needs --noise")
    p.add_argument("--f-max", type=finite_float(0.0, FORCE_LIMIT, low_open=True,
                                                unit="N"),
                   default=None, help="model-based: swing-up F_max [N] (2)")
    p.add_argument("--no-barriers", action="store_true",
                   help="model-based: Eq. 30 instead of 33")
    p.add_argument("--no-friction-ff", action="store_true",
                   help="model-based: no friction feed-forward")
    p.add_argument("--latch", action="store_true",
                   help="model-based: keep LQR once engaged")
    p.add_argument("--duration", type=finite_float(0.0, 3600.0, low_open=True,
                                                   unit="s"),
                   default=20.0, help="episode [s] (20; >= 5)")
    p.add_argument("--json", default=None, metavar="FILE",
                   help="write the summary as JSON here ('-': to stdout, no table)")
    p.set_defaults(func=_main)
