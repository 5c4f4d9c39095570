"""``jaxpole evaluate``: score the model-based controller on a batch of plants.

    jaxpole evaluate --n 4096 --build exact            # each plant's own parameters
    jaxpole evaluate --n 4096 --build nominal --noise  # nominal model, sensor noise
    jaxpole evaluate --build exact --no-barriers --f-max 3 --json out.json
    jaxpole evaluate --build nominal --noise --filter  # EKF on the controller's model

Plants are sampled from Table 3 (``--seed``); the episode starts hanging, lasts 20 s
at dt = 0.01 s with exact stick-slip friction, and success is `jaxpole.evaluate`'s.
Prints the `jaxpole.evaluate.summarize` dict as JSON (and writes it with ``--json``).
"""

from __future__ import annotations

import argparse
import json
import os
import time


def run_model_based(plants, *, build: str = "exact", noise: bool = False, seed: int = 0,
                    duration: float = 20.0, dt: float = 0.01, shard: bool = True,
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

    from jaxpole.controllers import make_filtered, model_based_from_params
    from jaxpole.controllers.observer import NOMINAL_MODEL, OWN_MODEL
    from jaxpole.evaluate import evaluate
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
    shard = shard and plants.batch_shape[0] % jax.local_device_count() == 0
    t0 = time.perf_counter()
    metrics = evaluate(
        ctrl, plants, jax.random.PRNGKey(seed), duration=duration, dt=dt,
        realism=realism,
        batched_controller=(build == "exact"), shard=shard,
    )
    jax.block_until_ready(metrics)
    return metrics, time.perf_counter() - t0


def _main(args) -> int:
    import jax

    from jaxpole.evaluate import summarize
    from jaxpole.params import sample_params

    plants = sample_params(jax.random.PRNGKey(args.seed), n=args.n)
    kwargs = dict(f_max=args.f_max, barriers=not args.no_barriers,
                  friction_compensation=not args.no_friction_ff, latch=args.latch)
    metrics, seconds = run_model_based(
        plants, build=args.build, noise=args.noise, seed=args.key,
        duration=args.duration, filtered=args.filter, **kwargs,
    )
    out = dict(summarize(metrics), build=args.build, noise=args.noise,
               filtered=args.filter,
               plants_seed=args.seed, key=args.key, seconds=seconds,
               devices=[str(d) for d in jax.local_devices()], **kwargs)
    text = json.dumps(out, indent=1)
    print(text)
    if args.json:
        os.makedirs(os.path.dirname(args.json) or ".", exist_ok=True)
        with open(args.json, "w") as f:
            f.write(text + "\n")
    return 0


def register(subparsers) -> None:
    """Add the ``evaluate`` sub-command (see the module docstring)."""
    p = subparsers.add_parser(
        "evaluate", help="score the model-based controller on Table-3 plants",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--n", type=int, default=4096, help="number of plants (4096)")
    p.add_argument("--seed", type=int, default=42, help="plant sample seed (42)")
    p.add_argument("--key", type=int, default=0, help="episode PRNG seed (0)")
    p.add_argument("--build", choices=("exact", "nominal"), default="exact",
                   help="controller from each plant's exact parameters, or from "
                        "the nominal plant (mismatch)")
    p.add_argument("--noise", action="store_true",
                   help="paper sensor noise (variance 0.01 on every state)")
    p.add_argument("--filter", action="store_true",
                   help="act on an EKF's estimate (model = the controller's); "
                        "needs --noise")
    p.add_argument("--f-max", type=float, default=2.0, help="swing-up F_max [N]")
    p.add_argument("--no-barriers", action="store_true", help="Eq. 30 instead of 33")
    p.add_argument("--no-friction-ff", action="store_true",
                   help="no friction feed-forward")
    p.add_argument("--latch", action="store_true", help="keep LQR once engaged")
    p.add_argument("--duration", type=float, default=20.0, help="episode [s]")
    p.add_argument("--json", default=None, help="write the summary here")
    p.set_defaults(func=_main)
