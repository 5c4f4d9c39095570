"""How the study scores a controller: trials under each sensing condition, and one
trajectory from the hanging pole.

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
from jaxpole.plant import SAMPLE_PERIOD, Realism
from jaxpole.simulate import simulate

DT = SAMPLE_PERIOD  # [s] simulation and model-based control period
DURATION = 20.0  # [s] episode length of every scored trial


def score(
    controller: Controller,
    trials: scenario.Trials,
    realism: Realism | None,
    *,
    batched: bool = False,
) -> dict:
    """`jaxpole.evaluate.summarize` of ``controller`` on ``trials`` (``DURATION`` s at
    ``DT``) under ``realism``; ``batched``: the controller's data carry the trials'
    batch axis."""
    metrics = evaluate(
        controller,
        trials.params,
        trials.key,
        states0=trials.states0,
        duration=DURATION,
        dt=DT,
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
) -> dict:
    """`score` under each of `scenario.sensing_conditions` and `scenario.FILTERED`:
    the paper noise with `make_filtered` on ``model`` in front of ``controller``
    (``own_model``: the model is the plant's own, so the filter's settings are
    `OWN_MODEL`, else `NOMINAL_MODEL`)."""
    conditions = scenario.sensing_conditions()
    out = {name: score(controller, trials, realism, batched=batched)
           for name, realism in conditions.items()}
    noise = conditions["paper_noise"]
    settings = OWN_MODEL if own_model else NOMINAL_MODEL
    filtered = make_filtered(controller, model, noise, **settings)
    out[scenario.FILTERED] = score(filtered, trials, noise, batched=batched)
    return out


def _shardable(trials: scenario.Trials) -> bool:
    return trials.states0.shape[0] % jax.local_device_count() == 0


def trajectory(
    controller: Controller, plant: CartPoleParams, realism, key, duration=DURATION
) -> dict:
    """One rollout from the hanging pole at rest: ``t`` [s], ``states`` (n+1, 4),
    ``force`` [N], ``pseudo_energy`` and the plant's ``rail_half_length`` [m], as
    NumPy arrays and floats."""
    state0 = jnp.array([0.0, 0.0, jnp.pi, 0.0])
    roll = jax.jit(
        lambda k: simulate(
            plant,
            controller,
            state0,
            k,
            n_steps=int(round(duration / DT)),
            dt=DT,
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


def score_everywhere(controller: Controller, cfg, key) -> dict:
    """A DDPG composite on the week-1 and week-2 rigs under every sensing condition
    (the filter's model: the nominal plant, as the agents were trained on Table 3),
    ``cfg.trials`` trials each (``cfg``: a `jaxpole.experiments.StudyConfig`)."""
    out = {}
    for week, plant in (
        ("week1", scenario.week1_plant()),
        ("week2", scenario.week2_plant()),
    ):
        trials = scenario.trials(plant, cfg.trials, jax.random.fold_in(key, len(out)))
        out[week] = score_conditions(controller, trials, nominal(), own_model=False)
    return out
