"""Scoring a trained pair with `jaxpole.evaluate` under the three sensing settings.

* ``"none"``: exact measurements;
* ``"lab"``: the rig's encoders (`LAB_REALISM`: quantisation 5.74e-5 m and
  1.53e-3 rad, noise std [5e-5 m, 0.01 m/s, 5e-4 rad, 0.05 rad/s]);
* ``"paper"``: Sec. 4.3's zero-mean Gaussian noise of variance 0.01 on every
  measured component (`jaxpole.plant.paper_sensor_noise`);
* ``"paper_ekf"``: the same noise, with the extended Kalman filter on the nominal
  plant in front of the composite (`jaxpole.controllers.make_filtered`).

`evaluate_pair(swingup, balance, ...)` runs the composite (swing-up, balancing at
``abs(theta) < 0.17`` rad) from the hanging pole for 20 s on ``n`` Table-3 plants
(``sample_params(key, n)``), the plant integrated at `jaxpole.plant.SCORING_STEP`
(1 ms), and returns ``{setting: jaxpole.evaluate.summarize(...)}``.
"""

from __future__ import annotations

import jax

from jaxpole.controller import Controller
from jaxpole.controllers.observer import make_filtered
from jaxpole.evaluate import evaluate, summarize
from jaxpole.params import nominal, sample_params
from jaxpole.plant import SCORING_STEP, Realism, lab_sensing, scoring_substeps, sensing
from jaxpole.rl.policy import controller_from_files, make_composite

SETTINGS = ("none", "lab", "paper", "paper_ekf")


# the rig's sensing under the name `jaxpole.rl` exports (one definition, in plant)
lab_realism = lab_sensing


def realism_for(setting: str) -> Realism | None:
    """The `jaxpole.plant.sensing` of ``setting`` (``"paper_ekf"``: ``"paper"``'s)."""
    if setting not in SETTINGS:
        raise ValueError(f"sensing setting must be one of {SETTINGS}, got {setting!r}")
    return sensing("paper" if setting == "paper_ekf" else setting)


def controller_for(setting: str, controller: Controller) -> Controller:
    """``controller`` as it runs under ``setting``: behind the EKF on the nominal plant
    for ``"paper_ekf"``, unchanged otherwise."""
    if setting == "paper_ekf":
        return make_filtered(controller, nominal(), realism_for(setting))
    realism_for(setting)  # validates the name
    return controller


def evaluate_pair(
    swingup: str,
    balance: str,
    *,
    n: int = 1000,
    seed: int = 123,
    settings=SETTINGS,
    shard: bool = True,
    step: float = SCORING_STEP,
) -> dict:
    """Success of the composite of the actors at path prefixes ``swingup`` and
    ``balance`` on ``n`` Table-3 plants (20 s from hanging), per sensing setting,
    the plant integrated at ``step`` [s] (default `jaxpole.plant.SCORING_STEP`,
    1 ms; a divisor of the 10 ms sample, ValueError otherwise)."""
    for s in settings:
        realism_for(s)  # validate before any compilation
    substeps = scoring_substeps(step)
    ctrl = make_composite(
        controller_from_files(swingup), controller_from_files(balance)
    )
    kp, ke = jax.random.split(jax.random.key(seed))
    plants = sample_params(kp, n=n)
    return {
        s: summarize(
            evaluate(controller_for(s, ctrl), plants, ke, realism=realism_for(s),
                     shard=shard, substeps=substeps)
        )
        for s in settings
    }
