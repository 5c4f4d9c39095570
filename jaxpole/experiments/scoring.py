"""How the study scores a controller: trials under each sensing condition, and one
trajectory from the hanging pole.

The scored plant integrates at `SCORING_STEP` (1 ms: RK4 with exact stick-slip
friction, ``DT / SCORING_STEP`` sub-steps of every 10 ms sample), whatever step a
policy was trained at; sensors and controllers keep their own periods (the sensors
and the model-based controller ``DT``, the DDPG pair 20 ms). The step is chosen by
``eval/scoring_step.py`` (its table in ``eval/README.md``): success at 1 ms matches
0.1 ms within the 95 % Wilson intervals, at 10 ms it does not. ``coarse=True``
scores the same trials at ``DT`` as well (``summary["coarse"]``), so the report can
show the 10 ms figure beside it.

Used by `jaxpole.experiments.study` (the model-based stages and the population) and
`jaxpole.experiments.rl_stage` (the DDPG pair); it imports neither.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxpole.controller import Controller
from jaxpole.controllers import make_filtered
from jaxpole.controllers.observer import NOMINAL_MODEL, OWN_MODEL
from jaxpole.dynamics import pseudo_energy
from jaxpole.evaluate import evaluate, summarize
from jaxpole.experiments import scenario
from jaxpole.params import CartPoleParams, nominal
from jaxpole.plant import SAMPLE_PERIOD, SCORING_STEP, Realism, scoring_substeps
from jaxpole.simulate import simulate

DT = SAMPLE_PERIOD  # [s] simulation and model-based control period
DURATION = 20.0  # [s] episode length of every scored trial


def score(
    controller: Controller,
    trials: scenario.Trials,
    realism: Realism | None,
    *,
    batched: bool = False,
    step: float = SCORING_STEP,
    coarse: bool = False,
) -> dict:
    """`jaxpole.evaluate.summarize` of ``controller`` on ``trials`` (``DURATION`` s,
    sensors at ``DT``, the plant integrated at ``step``) under ``realism``, plus
    ``scoring_step`` (``step`` [s]); ``batched``: the controller's data carry the
    trials' batch axis. ``coarse``: also the same trials with the plant at ``DT``,
    as ``coarse`` = ``{step, n, successes, success_rate, success_ci95,
    failure_counts}``."""
    out = _summary(controller, trials, realism, batched, scoring_substeps(step))
    out["scoring_step"] = float(step)
    if coarse and scoring_substeps(step) != 1:
        c = _summary(controller, trials, realism, batched, 1)
        out["coarse"] = {"step": DT, "n": c["n"],
                         "successes": c["failure_counts"]["success"],
                         **{k: c[k] for k in ("success_rate", "success_ci95",
                                              "failure_counts")}}
    return out


def _summary(controller, trials, realism, batched, substeps) -> dict:
    metrics = evaluate(
        controller,
        trials.params,
        trials.key,
        states0=trials.states0,
        duration=DURATION,
        dt=DT,
        substeps=substeps,
        realism=realism,
        batched_controller=batched,
        shard=_shardable(trials),
    )
    return summarize(metrics)


def score_conditions(
    controller: Controller,
    trials: scenario.Trials,
    model: CartPoleParams,
    *,
    own_model: bool,
    batched: bool = False,
    coarse: bool = False,
    raw_noise_trials: int | None = None,
) -> dict:
    """`score` under each of `scenario.sensing_conditions` and `scenario.FILTERED`:
    the paper noise with `make_filtered` on ``model`` in front of ``controller``
    (``own_model``: the model is the plant's own, so the filter's settings are
    `OWN_MODEL`, else `NOMINAL_MODEL`); ``coarse`` as in `score`.
    ``raw_noise_trials``: score the unfiltered paper noise on the first that many
    trials only (`scenario.head`; a ``batched`` controller's data cut alike),
    None: on all."""
    conditions = scenario.sensing_conditions()
    out = {}
    for name, realism in conditions.items():
        ctrl, cut = controller, trials
        if name == "paper_noise" and raw_noise_trials is not None:
            cut = scenario.head(trials, raw_noise_trials)
            if batched:
                ctrl = jax.tree.map(lambda a: a[:raw_noise_trials], controller)
        out[name] = score(ctrl, cut, realism, batched=batched, coarse=coarse)
    noise = conditions["paper_noise"]
    settings = OWN_MODEL if own_model else NOMINAL_MODEL
    filtered = make_filtered(controller, model, noise, **settings)
    out[scenario.FILTERED] = score(filtered, trials, noise, batched=batched,
                                   coarse=coarse)
    return out


def _shardable(trials: scenario.Trials) -> bool:
    return trials.states0.shape[0] % jax.local_device_count() == 0


def trajectory(
    controller: Controller, plant: CartPoleParams, realism, key, duration=DURATION
) -> dict:
    """One rollout from the hanging pole at rest, the plant integrated at
    `SCORING_STEP`: ``t`` [s], ``states`` (n+1, 4) every ``DT``, ``force`` [N],
    ``pseudo_energy`` and the plant's ``rail_half_length`` [m], as NumPy arrays
    and floats."""
    state0 = jnp.array([0.0, 0.0, jnp.pi, 0.0])
    roll = jax.jit(
        lambda k: simulate(
            plant,
            controller,
            state0,
            k,
            n_steps=int(round(duration / DT)),
            dt=DT,
            substeps=scoring_substeps(),
            realism=realism,
        )
    )(key)
    states = np.asarray(roll.states)
    return {
        "t": DT * np.arange(states.shape[0]),
        "states": states,
        "force": np.asarray(roll.forces),
        "pseudo_energy": np.asarray(pseudo_energy(plant, roll.states)),
        "rail_half_length": float(plant.rail_half_length),
    }


def score_everywhere(controller: Controller, cfg, key, *, coarse: bool = True) -> dict:
    """A DDPG composite on the week-1 and week-2 rigs under every sensing condition
    (the filter's model: the nominal plant, as the agents were trained on Table 3),
    ``cfg.trials`` trials each (``cfg``: a `jaxpole.experiments.StudyConfig`), with
    the 10 ms figures beside them (``coarse``, as in `score`)."""
    out = {}
    for week, plant in (
        ("week1", scenario.week1_plant()),
        ("week2", scenario.week2_plant()),
    ):
        trials = scenario.trials(plant, cfg.trials, jax.random.fold_in(key, len(out)))
        out[week] = score_conditions(controller, trials, nominal(), own_model=False,
                                     coarse=coarse)
    return out
