"""``jaxpole evaluate``: score a controller on a batch of Table-3 plants.

    jaxpole evaluate --n 4096 --build exact            # model-based, each plant's own
    jaxpole evaluate --n 4096 --build nominal --noise  # nominal model, sensor noise
    jaxpole evaluate --noise --filter                  # behind the EKF (own model)
    jaxpole evaluate --policy shipped --noise --filter # the shipped DDPG pair
    jaxpole evaluate --policy runs/pair0 --json s.json # a pair trained by jaxpole

The controller is the model-based one (default; ``--build``, ``--f-max``, ... shape
it) or a trained DDPG pair (``--policy DIR_OR_PREFIX``, loaded with
`jaxpole.rl.load_policy`; ``shipped``: the pair in jaxpole/policies). Plants are
sampled from Table 3 (``--seed``); each episode starts hanging, lasts ``--duration``
(20 s) at dt = 0.01 s with exact stick-slip friction, and success is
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


def policy_controller(path: str, *, noise: bool = False, filtered: bool = False):
    """A trained pair as a controller: ``(controller, realism)``.

    ``path``: a directory or prefix `jaxpole.rl.load_policy` reads, or ``"shipped"``.
    ``filtered``: behind the EKF on the nominal plant told of the paper's noise.
    """
    from jaxpole.plant import paper_sensor_noise
    from jaxpole.rl import load_policy

    if filtered and not noise:
        raise ValueError("filtered=True needs noise=True: with exact sensing there is "
                         "nothing to filter")
    realism = paper_sensor_noise() if noise else None
    where = None if path == "shipped" else path
    try:
        ctrl = load_policy(where, sensors=realism if filtered else None)
    except (OSError, ValueError, KeyError) as err:
        detail = err.strerror if isinstance(err, OSError) and err.strerror else err
        raise UsageError(
            f"--policy {path!r} cannot be loaded ({_flat(detail)}); allowed: "
            "'shipped' or a directory/prefix written by `python -m jaxpole.rl.pair` "
            "or `jaxpole train`"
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

    if args.policy is not None:
        given = [flag for name, flag in _MODEL_OPTIONS.items()
                 if getattr(args, name) not in (None, False)]
        if given:
            raise UsageError(
                f"{given[0]} shapes the model-based controller and cannot be used with "
                f"--policy {args.policy!r}; allowed: one or the other"
            )
        if args.policy != "shipped" and not _policy_exists(args.policy):
            raise UsageError(
                f"--policy {args.policy!r}: no such directory or file prefix; allowed: "
                "'shipped' or what `python -m jaxpole.rl.pair` / `jaxpole train` wrote"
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
    """``value`` with every non-finite float replaced by None (valid JSON)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value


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
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    tmp = path + ".tmp"
    with open(tmp, "w") as fh:
        fh.write(text + "\n")
    os.replace(tmp, path)


def _main(args) -> int:
    check_args(args)
    import jax

    from jaxpole.evaluate import compile_evaluation, summarize
    from jaxpole.params import sample_params

    plants = sample_params(jax.random.PRNGKey(args.seed), n=args.n)
    if args.policy is None:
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
        settings = dict(controller=f"policy {args.policy}", policy=args.policy)
    shard = args.n % jax.local_device_count() == 0
    _log(f"jaxpole evaluate: compiling {args.n} episodes of {args.duration:g} s ...",
         end=" ")
    t0 = time.perf_counter()
    run = compile_evaluation(ctrl, plants, jax.random.PRNGKey(args.key),
                             duration=args.duration, dt=DT, realism=realism,
                             batched_controller=batched, shard=shard)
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
    p.add_argument("--policy", metavar="DIR_OR_PREFIX", default=None,
                   help="score a trained DDPG pair instead of the model-based "
                        "controller ('shipped': jaxpole/policies)")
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
