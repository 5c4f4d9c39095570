"""The paper's study end to end: identify -> design -> train -> compare.

`run_study` runs every stage and returns a results dictionary (plain Python numbers and
NumPy arrays for the figures); `jaxpole.experiments.report` turns it into a report.
Stages, each a function of its own:

1. `identification`: the friction pushes (Sec. 2.2) and the excited swing (Sec. 2.3)
   on the week-1 rig with lab sensing, identified by `jaxpole.sysid`; and the friction
   identification of real pushes from a lab rig (``shared/data/complexpendulum``).
2. `model_based`: the controller of Sec. 3 built from the identified values, scored on
   the rig (Table 4, week 1), with the ablations of Sec. 5.2/5.4 (barriers, F_max).
3. `week_two`: the rig after its friction changed, with the old and re-identified
   parameters (Table 4, week 2).
4. `reinforcement_learning`: the two DDPG agents (trained with the budget's settings,
   or the shipped pair), scored the same way (Table 5); with ``paper_ddpg`` also the
   paper's Table 2 pair as written.
5. `population`: every controller on a batch of Table 3 plants (robustness).
6. `robustness_stage`: each controller's success over 2-D grids of plant mismatch
   against its model (`jaxpole.experiments.robustness`; `map_controllers`).

Every controller is scored under lab sensing, under the paper's noise, and under that
noise behind the extended Kalman filter on the controller's own model
(`scenario.FILTERED`, `jaxpole.controllers.make_filtered`), on a plant integrated at
`jaxpole.experiments.scoring.SCORING_STEP`; the model-based controller and the DDPG
pair also at 10 ms (``coarse``), for the report to show beside it. The controllers
built from an identified model are `model_controllers`' columns: the paper's
model-based controller and, with ``mpc`` (the default; `jaxpole study --no-mpc`
leaves it out), the MPC (`mpc_controller`), on the same trials.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxpole import sysid
from jaxpole.controller import Controller
from jaxpole.controllers import make_model_based, make_mpc, model_based_from_params
from jaxpole.experiments import robustness, scenario
from jaxpole.experiments.scoring import (
    DT,
    DURATION,
    SCORING_STEP,
    score,
    score_conditions,
    scoring_substeps,
    trajectory,
)
from jaxpole.params import (
    CartPoleParams,
    nominal,
    plant_from_xi,
    sample_params,
    table3_ranges,
    xi,
)
from jaxpole.rl import recipes
from jaxpole.sysid.inertial import identify_inertial
from jaxpole.sysid.io import read_complexpendulum


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    """How much of the study to run.

    Attributes:
      trials: episodes per (controller, plant, sensing) cell of Tables 4-5.
      population: Table 3 plants in the robustness comparison.
      f_max_sweep: forces F_max [N] of the model-based sweep.
      train: train the two DDPG agents (True) or load the shipped pair (False).
      recipe: the `jaxpole.rl.recipes` recipe the two agents are trained with
        (`jaxpole.rl.train_pair`; default `jaxpole.rl.recipes.DEFAULT`, the
        shipped pair's with seed 0, about 4 min on 2 cores).
      paper_ddpg: also train the paper's DDPG as written (the recipe ``"paper"``:
        Table 2 at the paper's episode counts) and score it beside the other pair
        (`rl_stage.train_paper_pair`).
      seed: the study's root seed.
      data_dir: where the real lab pushes are (None: ``../shared/data`` beside the
        repository, skipped when absent).
      map_size: grid points along each axis of the robustness maps
        (`robustness.default_maps`; int >= 2).
      map_trials: episodes per cell of the robustness maps (int >= 1).
      mpc: score the MPC column (`mpc_controller`; `jaxpole study --no-mpc`
        leaves it out): its episodes cost ~100x the others'.
      raw_noise_plants: how many of the population's plants (the first) are
        scored with the raw paper noise, a condition every controller has failed
        (``docs/cli.md``, `jaxpole study`); the other conditions score all
        ``population``. An even int >= 2 (more than ``population``: all), or None:
        ``trials``, whose batch shape Tables 4-5 have compiled already.
    """

    trials: int = 100
    population: int = 1000
    f_max_sweep: tuple[float, ...] = (2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0, 6.0)
    train: bool = True
    recipe: str = recipes.DEFAULT
    paper_ddpg: bool = False
    seed: int = 0
    data_dir: str | None = None
    map_size: int = 6
    map_trials: int = 4
    mpc: bool = True
    raw_noise_plants: int | None = None

    def __post_init__(self):
        for name, low in (("map_size", 2), ("map_trials", 1)):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < low:
                raise ValueError(
                    f"StudyConfig.{name} = {value!r} must be an int >= {low}"
                )
        for name in ("trials", "population", "raw_noise_plants"):
            value = getattr(self, name)
            none_ok = name == "raw_noise_plants"
            if value is None and none_ok:
                continue
            if not isinstance(value, int) or value < 2 or value % 2:
                raise ValueError(
                    f"StudyConfig.{name} = {value!r} must be an even int >= 2 "
                    + ("or None (as many as trials) " if none_ok else "")
                    + "(batches are split over the CPU devices)"
                )
        for name in ("train", "paper_ddpg", "mpc"):
            value = getattr(self, name)
            if not isinstance(value, bool):
                raise ValueError(
                    f"StudyConfig.{name} = {value!r} must be True or False"
                )
        if self.recipe not in recipes.NAMES:
            raise ValueError(
                f"StudyConfig.recipe = {self.recipe!r} must be one of "
                f"{recipes.NAMES} (jaxpole.rl.recipes)"
            )
        if not self.f_max_sweep or min(self.f_max_sweep) <= 0:
            raise ValueError(
                f"StudyConfig.f_max_sweep = {self.f_max_sweep!r} must be "
                "a non-empty list of forces > 0"
            )


# ---------------------------------------------------------------------------------
# 1. identification
# ---------------------------------------------------------------------------------


def identify_rig(plant: CartPoleParams, key: jax.Array) -> dict:
    """Identify friction, then the inertial parameters, of one rig (lab sensing)."""
    k_push, k_swing = jax.random.split(key)
    sensing = sysid.realistic_sensing()
    pushes = sysid.push_experiment(
        plant, sysid.PAPER_PUSH_FORCES, k_push, sensing=sensing
    )
    fr = sysid.identify_friction(pushes.as_pushes())
    swing = sysid.swing_experiment(
        plant, k_swing, sensing=sensing, coulomb=fr.coulomb, viscous=fr.viscous
    )
    m = np.asarray(swing.measured)
    inert = identify_inertial(
        np.asarray(swing.t),
        m[:, 0],
        m[:, 1],
        m[:, 2],
        m[:, 3],
        np.asarray(swing.force),
        gravity=float(plant.gravity),
        coulomb=float(fr.coulomb),
        viscous=float(fr.viscous),
        differentiate=True,
    )
    return {
        "true_kp": [
            float(xi(plant)[0]),
            float(plant.coulomb_friction),
            float(plant.viscous_friction),
        ],
        "kp": [float(fr.total_mass), float(fr.coulomb), float(fr.viscous)],
        "routes": _routes(fr),
        "friction_status": sysid.status_message(int(fr.status)),
        "true_xi": [float(v) for v in np.asarray(xi(plant))],
        "xi": [float(v) for v in np.asarray(inert.xi)],
        "xi_condition": float(inert.condition),
        "inertial_status": sysid.status_message(int(inert.status)),
        "push_plot": _push_plot(pushes, fr),
    }


def _routes(fr) -> dict:
    """Each identification route's ``[M+m, F_c, k]`` and status message."""
    return {
        name: {
            "kp": [float(v) for v in np.asarray(r.kp)],
            "status": sysid.status_message(int(r.status)),
        }
        for name, r in fr.routes().items()
    }


def _push_plot(pushes, fr, force=5.4) -> dict:
    """Data of Fig. 6: the push nearest ``force`` [N], measured, and both fits."""
    i = int(np.argmin(np.abs(np.asarray(pushes.force) - force)))
    mask = np.asarray(pushes.mask[i]) > 0
    t = np.asarray(pushes.t[i])[mask]
    tau = t - t[0]
    f_in = float(pushes.force[i])
    p1, p2 = (float(v) for v in np.asarray(fr.transfer_function.params[i]))
    p3, p4 = (float(v) for v in np.asarray(fr.curve_fit.params[i]))
    x0_tf = float(fr.transfer_function.offset[i])
    x0_cf = float(fr.curve_fit.offset[i])
    # Eq. (8)-(9): x = p1 F_in / p2 (t - (1 - e^{-p2 t}) / p2); Eq. (10)-(11) likewise
    x_tf = x0_tf + p1 * f_in / p2 * (tau - (1 - np.exp(-p2 * tau)) / p2)
    x_cf = x0_cf + p3 * (tau - (1 - np.exp(-p4 * tau)) / p4)
    return {
        "t": tau,
        "x": np.asarray(pushes.x[i])[mask],
        "x_tf": x_tf,
        "x_cf": x_cf,
        "force": f_in,
    }


def identify_real_pushes(data_dir: str | None) -> dict | None:
    """Friction identification of the real lab pushes (None when the data is absent)."""
    folder = os.path.join(data_dir or _default_data_dir(), "complexpendulum")
    if not os.path.isdir(folder):
        return None
    xml = os.path.join(folder, "params.xml")
    # the pushes (Beschl*.csv, "acceleration"); FreeFall*.csv are free swings
    names = sorted(n for n in os.listdir(folder)
                   if n.startswith("Beschl") and n.endswith(".csv"))
    pushes = [
        read_complexpendulum(os.path.join(folder, n), params_xml=xml).push()
        for n in names
    ]
    fr = sysid.identify_friction(pushes)
    return {
        "files": names,
        "kp": [float(fr.total_mass), float(fr.coulomb), float(fr.viscous)],
        "routes": _routes(fr),
        "status": sysid.status_message(int(fr.status)),
    }


def _default_data_dir() -> str:
    here = os.path.dirname(os.path.abspath(__file__))
    return os.path.abspath(os.path.join(here, "..", "..", "..", "shared", "data"))


# ---------------------------------------------------------------------------------
# 2-3. model-based control, week 1 and week 2
# ---------------------------------------------------------------------------------


def _model_based(ident: dict, **kw) -> Controller:
    _, coulomb, viscous = ident["kp"]
    return make_model_based(jnp.asarray(ident["xi"]), coulomb, viscous, **kw)


def _identified_plant(ident: dict) -> CartPoleParams:
    """The plant the identification describes (the model-based controller's model)."""
    _, coulomb, viscous = ident["kp"]
    return plant_from_xi(jnp.asarray(ident["xi"]), coulomb, viscous)


def mpc_controller(model: CartPoleParams) -> Controller:
    """The MPC planning on ``model`` (`jaxpole.controllers.mpc.make_mpc`, its
    defaults): the one place the study builds its third controller."""
    return make_mpc(model)


def model_controllers(ident: dict, *, mpc: bool = True
                      ) -> dict[str, tuple[Controller, CartPoleParams, bool]]:
    """The controllers built from one identification (``ident``: `identify_rig`'s
    ``kp`` and ``xi``), by column: ``"model_based"`` (Sec. 3) and ``"mpc"``
    (`mpc_controller`, when ``mpc``), each with the model it was built from (the
    EKF's model in front of it) and whether the EKF treats that model as the plant's
    own (`score_conditions`' ``own_model``): the paper's controller's does (its
    Table 4 setting), the MPC's allows for model error (`NOMINAL_MODEL`; the
    measurement behind it: ``docs/mpc.md``)."""
    plant = _identified_plant(ident)
    out = {"model_based": (_model_based(ident), plant, True)}
    if mpc:
        out["mpc"] = (mpc_controller(plant), plant, False)
    return out


def _score_columns(ident: dict, trials: scenario.Trials, cfg: StudyConfig
                   ) -> dict[str, dict]:
    """Every `model_controllers` column on ``trials`` under every sensing condition
    (the model-based controller with its 10 ms figures)."""
    return {
        name: score_conditions(ctrl, trials, model, own_model=own,
                               coarse=name == "model_based")
        for name, (ctrl, model, own) in model_controllers(ident, mpc=cfg.mpc).items()
    }


def model_based(ident: dict, plant, cfg: StudyConfig, key) -> dict:
    """Table 4 week 1, the F_max sweep and the barrier ablation (Fig. 9); the other
    `model_controllers` columns on the same trials in ``columns``."""
    k_trials, k_traj = jax.random.split(key)
    trials = scenario.trials(plant, cfg.trials, k_trials)
    columns = _score_columns(ident, trials, cfg)
    out = {"week1": columns.pop("model_based"),
           "columns": {name: {"week1": c} for name, c in columns.items()}}
    lab = scenario.sensing_conditions()["lab"]
    out["f_max_sweep"] = []
    for f in cfg.f_max_sweep:
        s = score(_model_based(ident, f_max=f), trials, lab)
        out["f_max_sweep"].append({"f_max": f, **{k: s[k] for k in (
            "success_rate", "success_ci95", "n", "scoring_step")}})
    with_b = _model_based(ident)
    without_b = _model_based(ident, barriers=False)
    out["barriers"] = {
        "with": out["week1"]["lab"],  # the same controller, trials and sensing
        "without": score(without_b, trials, lab),
    }
    out["trajectory"] = trajectory(with_b, plant, lab, k_traj)
    out["trajectory_no_barriers"] = trajectory(without_b, plant, lab, k_traj)
    return out


def week_two(ident_week1: dict, cfg: StudyConfig, key) -> dict:
    """Table 4 week 2: old parameters versus parameters identified anew; the other
    `model_controllers` columns on the same trials in ``columns``."""
    plant = scenario.week2_plant()
    k_id, k_trials = jax.random.split(key)
    ident2 = identify_rig(plant, k_id)
    trials = scenario.trials(plant, cfg.trials, k_trials)
    out = {"identification": {k: v for k, v in ident2.items() if k != "push_plot"},
           "columns": {}}
    for label, ident in (("old_parameters", ident_week1), ("reidentified", ident2)):
        columns = _score_columns(ident, trials, cfg)
        out[label] = columns.pop("model_based")
        for name, c in columns.items():
            out["columns"].setdefault(name, {})[label] = c
    return out


# ---------------------------------------------------------------------------------
# 4. reinforcement learning
# ---------------------------------------------------------------------------------


def reinforcement_learning(
    cfg: StudyConfig, out_dir: str, key, log: Callable[[str], None]
) -> dict:
    """Train (or load) the two agents and score the composite policy (Table 5)."""
    from jaxpole.experiments import rl_stage

    return rl_stage.run(cfg, out_dir, key, log)


# ---------------------------------------------------------------------------------
# 5. population
# ---------------------------------------------------------------------------------


def population(
    cfg: StudyConfig, key, rl_controllers: dict[str, Controller], ident: dict
) -> dict:
    """Success over Table 3 plants: model-based with exact / nominal / identified
    parameters, the RL composite, and the MPC from the identified model
    (`mpc_controller`, with ``cfg.mpc``); all but the MPC with their 10 ms figures;
    the raw paper noise on the first ``cfg.raw_noise_plants`` (default
    ``cfg.trials``) plants."""
    k_p, k_trial = jax.random.split(key)
    plants = sample_params(k_p, table3_ranges(), n=cfg.population)
    trials = scenario.trials(CartPoleParams(), cfg.population, k_trial)
    trials = trials.replace(params=plants)
    # name: (controller, the filter's model, whether it is each plant's own, batched)
    controllers: dict[str, tuple[Controller, CartPoleParams, bool, bool]] = {
        "model_based_exact": (model_based_from_params(plants), plants, True, True),
        "model_based_nominal": (model_based_from_params(nominal()), nominal(), False,
                                False),
        "model_based_identified": (_model_based(ident), _identified_plant(ident),
                                   False, False),
    }
    for name, ctrl in rl_controllers.items():
        controllers[name] = (ctrl, nominal(), False, False)
    mpc = mpc_controller(_identified_plant(ident)) if cfg.mpc else None
    if mpc is not None:
        controllers["mpc_identified"] = (mpc, _identified_plant(ident), False, False)
    raw = min(cfg.raw_noise_plants or cfg.trials, cfg.population)
    return {
        name: score_conditions(ctrl, trials, model, own_model=own, batched=batched,
                               coarse=not name.startswith("mpc"),
                               raw_noise_trials=raw)
        for name, (ctrl, model, own, batched) in controllers.items()
    }


# ---------------------------------------------------------------------------------
# 6. robustness maps
# ---------------------------------------------------------------------------------


def map_controllers(model: CartPoleParams, policy: Controller, *, mpc: bool = True
                    ) -> dict[str, tuple[Controller, CartPoleParams | None]]:
    """The controllers of the robustness maps, each with the model it was built from
    (None for the DDPG pair, trained on Table 3's plants): the paper's model-based
    controller and, when ``mpc``, the MPC (`mpc_controller`), both
    from ``model``, and ``policy``."""
    out: dict[str, tuple[Controller, CartPoleParams | None]] = {
        "model_based": (model_based_from_params(model), model),
        "ddpg": (policy, None),
    }
    if mpc:
        out["mpc"] = (mpc_controller(model), model)
    return out


def robustness_stage(
    controllers: dict[str, tuple[Controller, CartPoleParams | None]],
    key: jax.Array,
    maps=None,
    trials: int = 4,
) -> dict:
    """Every controller of ``controllers`` (`map_controllers`) on every map of
    ``maps`` (default `robustness.default_maps`), ``trials`` episodes per cell with
    lab sensing, the plant integrated at `SCORING_STEP`; the same plants, starts and
    noise draws for every controller (one key per map).

    Returns ``{"maps": {map name: {controller: robustness.robustness_map result}},
    "models": {controller: {field: value} of its model, or None}, "trials",
    "sensing", "scoring_step"}``.
    """
    maps = robustness.default_maps() if maps is None else tuple(maps)
    out: dict[str, Any] = {"trials": trials, "sensing": "lab",
                           "scoring_step": SCORING_STEP, "maps": {}, "models": {}}
    for name, (_, model) in controllers.items():
        out["models"][name] = (None if model is None else
                               {f: float(getattr(model, f))
                                for f in robustness.MAP_FIELDS})
    lab = scenario.sensing_conditions()["lab"]
    for i, axes in enumerate(maps):
        k = jax.random.fold_in(key, i)
        out["maps"][axes.name] = {
            name: robustness.robustness_map(
                ctrl, axes, k, trials=trials, realism=lab, dt=DT,
                substeps=scoring_substeps(), duration=DURATION)
            for name, (ctrl, _) in controllers.items()
        }
    return out


# ---------------------------------------------------------------------------------


def _rl_controllers(rl: dict) -> dict[str, Controller]:
    """The DDPG composites of the population comparison, by row name."""
    if rl.get("shipped_controller") is None:
        out = {"rl_composite": rl["controller"]}
    else:
        out = {"rl_trained_now": rl["controller"],
               "rl_shipped": rl["shipped_controller"]}
    if rl.get("paper_controller") is not None:
        out["rl_paper_table2"] = rl["paper_controller"]
    return out


def run_study(
    cfg: StudyConfig, out_dir: str, log: Callable[[str], None] = print
) -> dict[str, Any]:
    """Run every stage; returns the results (figures' data included)."""
    os.makedirs(out_dir, exist_ok=True)
    key = jax.random.key(cfg.seed)
    keys = dict(
        zip(
            ("ident", "mb", "week2", "rl", "pop", "real"),
            jax.random.split(key, 6),
            strict=True,
        )
    )
    results: dict[str, Any] = {
        "config": dataclasses.asdict(cfg),
        "device": str(jax.devices()),
        "timings": {},
    }

    def stage(name, fn, *args):
        log(f"[study] {name} ...")
        start = time.perf_counter()
        value = fn(*args)
        elapsed = time.perf_counter() - start
        results["timings"][name] = elapsed
        log(f"[study] {name} done in {elapsed:.1f} s")
        return value

    plant = scenario.week1_plant()
    results["identification"] = stage(
        "identification", identify_rig, plant, keys["ident"]
    )
    results["real_pushes"] = stage(
        "real lab pushes", identify_real_pushes, cfg.data_dir
    )
    results["model_based"] = stage(
        "model-based control",
        model_based,
        results["identification"],
        plant,
        cfg,
        keys["mb"],
    )
    results["week2"] = stage(
        "week two", week_two, results["identification"], cfg, keys["week2"]
    )
    rl = stage(
        "reinforcement learning", reinforcement_learning, cfg, out_dir, keys["rl"], log
    )
    results["rl"] = rl
    results["population"] = stage(
        "population",
        population,
        cfg,
        keys["pop"],
        _rl_controllers(rl),
        results["identification"],
    )
    # the other columns of Table 4, gathered by controller
    results["columns"] = {}
    for part in (results["model_based"], results["week2"]):
        for name, cells in part.pop("columns").items():
            results["columns"].setdefault(name, {}).update(cells)
    maps = robustness.default_maps(cfg.map_size, cfg.map_size)
    results["robustness"] = stage(
        "robustness maps",
        robustness_stage,
        map_controllers(_identified_plant(results["identification"]),
                        rl["controller"], mpc=cfg.mpc),
        jax.random.fold_in(keys["pop"], 1),
        maps,
        cfg.map_trials,
    )
    for name in ("controller", "shipped_controller", "paper_controller"):
        rl.pop(name, None)
    return results
