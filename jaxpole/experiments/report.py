"""The study's report: ``report.md`` with tables and figures, and ``results.json``."""

from __future__ import annotations

import json
import os

import numpy as np

from jaxpole.experiments import figures, scenario
from jaxpole.plant import PAPER_NOISE_VARIANCE


def _departures(recipe: str | None = None) -> list[str]:
    """The departures of ``recipe`` (a `jaxpole.rl.recipes` name, default
    `jaxpole.rl.recipes.DEFAULT`) from Table 2 (`paper_config`), as Markdown
    bullets, one per `Departure` in the registry's order: the agent, ``field
    paper -> recipe`` and its reason (the pair's: how the two are trained)."""
    from jaxpole.rl import recipes
    from jaxpole.rl.config import paper_config

    rec = recipes.get(recipes.DEFAULT if recipe is None else recipe)
    show = lambda v: f"{v:.4g}" if isinstance(v, float) else repr(v)  # noqa: E731
    lines = []
    for agent in recipes.AGENTS:
        paper = (recipes.PAIR_FIELDS if agent == "pair"
                 else paper_config(agent).flat_dict())
        config = rec.pair() if agent == "pair" else rec.config(agent).flat_dict()
        for d in rec.departures.get(agent, ()):
            lines.append(f"- {agent}: `{d.field}` {show(paper[d.field])} -> "
                         f"{show(config[d.field])}: {d.reason}.")
    return lines or ["- none: Table 2 as written."]


def _percent(fraction) -> str:
    return "-" if fraction is None else f"{100 * fraction:.1f} %"


def _pct(summary: dict) -> str:
    """A success rate with its 95 % Wilson interval and the trial count, e.g.
    ``99.6 % [98.9, 99.9] of 1000``; with the coarse step's figure beside it where
    its success count differs (``scoring.score``'s ``coarse``)."""
    lo, hi = summary["success_ci95"]
    text = (f"{100 * summary['success_rate']:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}] "
            f"of {summary['n']}")
    coarse = summary.get("coarse")
    if coarse and coarse["successes"] != round(summary["success_rate"] * summary["n"]):
        text += f" ({1e3 * coarse['step']:g} ms: {100 * coarse['success_rate']:.1f} %)"
    return text


MAP_TITLES = {
    "pole_com-coulomb_friction": "pole length x Coulomb friction",
    "cart_mass-viscous_friction": "cart mass x viscous friction",
}


def map_figures(maps: dict, out_dir: str) -> dict[str, str]:
    """One heat map per pair of parameters of ``maps`` (`study.robustness_stage`'s
    results), the controllers side by side, Table 3's range dashed, each model's
    values crossed; returns map name -> PNG path."""
    from jaxpole.experiments.robustness import table3_span

    out = {}
    for name, by_controller in maps["maps"].items():
        first = next(iter(by_controller.values()))
        spans = {f: table3_span(f) for f in (first["x"], first["y"])}
        out[name] = figures.robustness_maps(
            by_controller, os.path.join(out_dir, f"robustness_{name}.png"),
            spans=spans, models=maps["models"],
            title=(f"Success over {MAP_TITLES.get(name, name)} ({maps['trials']} "
                   f"trials a cell, lab sensing, plant at "
                   f"{1e3 * maps['scoring_step']:g} ms)"))
    return out


def robustness_lines(maps: dict, fig: dict[str, str]) -> list[str]:
    """The robustness maps' section: each map's overall success per controller
    (with its interval) and its figure."""
    names = list(next(iter(maps["maps"].values())))
    lines = [
        f"Each cell: {maps['trials']} episodes from the hanging pole (own start and "
        f"noise), lab sensing, the plant integrated at "
        f"{1e3 * maps['scoring_step']:g} ms; the other parameters nominal. Dashed: "
        "Table 3's range; x: the values of the model the controller was built from "
        "(the DDPG pair has none: it was trained on Table 3's plants). The same "
        "plants, starts and noise draws for every controller "
        "(`jaxpole.experiments.robustness`).",
        "",
        "| map | cells | " + " | ".join(names) + " |",
        "| --- | --- | " + " | ".join("---" for _ in names) + " |",
    ]
    for name, by_controller in maps["maps"].items():
        first = by_controller[names[0]]
        cells = f"{len(first['y_values'])} x {len(first['x_values'])}"
        row = []
        for c in names:
            o = by_controller[c]["overall"]
            row.append(_pct({"success_rate": o["success_rate"],
                              "success_ci95": o["success_ci95"], "n": o["n"]}))
        lines.append(f"| {MAP_TITLES.get(name, name)} | {cells} | "
                     + " | ".join(row) + " |")
    lines.append("")
    lines += [f"![robustness {name}]({os.path.basename(path)})" for name, path in
              fig.items()]
    return lines


def _conds(cell: dict) -> str:
    """Success under lab sensing, paper noise and paper noise + EKF, as table cells."""
    names = (*scenario.sensing_conditions(), scenario.FILTERED)
    return " | ".join(_pct(cell[name]) for name in names)


COLUMN_LABELS = {"model_based": "model-based (Sec. 3)", "mpc": "MPC"}


def _vec(values, digits=4) -> str:
    return "[" + ", ".join(f"{v:.{digits}f}" for v in values) + "]"


def _jsonable(obj):
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items() if not k.startswith("_")}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return None  # figure data: in the PNGs, not the JSON
    if isinstance(obj, float | np.floating):
        return None if not np.isfinite(obj) else float(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def _failures(summary: dict) -> str:
    counts = {
        k: v for k, v in summary["failure_counts"].items() if k != "success" and v
    }
    return ", ".join(f"{k} {v}" for k, v in counts.items()) or "-"


PAPER_ROW = "paper's DDPG (Table 2 as written, `paper_config`)"


def _rl_lines(rl: dict, fig: dict) -> list[str]:
    """Section 3 (Table 5): training lengths, Fig. 10, the departures from Table 2,
    and the scores of the pair(s) ``rl`` holds (`rl_stage.run`'s results; ``fig``:
    figure paths by name)."""
    paper = rl.get("paper")
    training = list(rl.get("training", {}).items())
    if paper:
        training += [(f"{task}, Table 2 as written", t)
                     for task, t in paper["training"].items()]
    lines = []
    if training:
        lines += [
            "| agent | iterations x envs | env steps | episodes of 10 s | wall time |",
            "| --- | --- | --- | --- | --- |",
        ]
        lines += [
            f"| {name} | {t['iterations']} x {t['num_envs']} | {t['env_steps']:,} "
            f"| {t['episodes']:,.0f} | {t['wall_s']:.0f} s |"
            for name, t in training
        ]
        lines.append("")
    if rl.get("total_s") is not None:
        lines += [f"Both agents of this run: {rl['total_s']:.0f} s of wall time in "
                  "all, compile included (their runs overlap where they train side "
                  "by side).", ""]
    if rl.get("training"):
        lines += [
            _exported_sentence(rl.get("recipe")),
            "",
            f"![Fig. 10]({os.path.basename(fig['10'])})",
            "",
        ]
    lines += ["Where the recipe departs from the paper (Table 2 as written, "
              "`jaxpole.rl.paper_config`; field paper -> recipe: why; "
              "`jaxpole.rl.recipes`):", "",
              *_departures(rl.get("recipe")), ""]
    if paper:
        from jaxpole.rl.recipes import PAPER_EPISODES

        t, n = paper["training"], PAPER_EPISODES
        lines += [
            f"The row *{PAPER_ROW}* is Table 2 as written, trained in this run at "
            f"the paper's episode counts ({n['swingup']} swing-up and "
            f"{n['balance']} balancing episodes: {t['swingup']['iterations']} and "
            f"{t['balance']['iterations']} iterations x "
            f"{t['swingup']['num_envs']} environments, "
            f"{t['swingup']['episodes']:,.0f} and {t['balance']['episodes']:,.0f} "
            "episodes of 10 s), the two agents apart as the paper trained them (no "
            "hand-over), with the study's seed; its last actors are scored on the "
            "same trials as the other rows "
            f"({paper['total_wall_s']:.0f} s of training).",
            "",
            f"![Fig. 10, Table 2 as written]({os.path.basename(fig['10_paper'])})",
            "",
        ]
    same = rl.get("same_as_shipped") or {}
    label = "trained in this run" if rl["trained"] else "shipped pair"
    if rl["trained"] and not rl.get("shipped_scores"):
        label += " (the shipped pair)"
    rows = [(label, rl["scores"])]
    if rl.get("shipped_scores"):
        made_by = same.get("shipped_command")
        rows.append(("shipped pair" + (f" (trained by `{made_by}`)" if made_by
                                       else ""), rl["shipped_scores"]))
    if paper:
        rows.append((PAPER_ROW, paper["scores"]))
    lines += [
        "| policy | week 1: lab | paper noise | + EKF | week 2: lab | paper noise | "
        "+ EKF |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    lines += [f"| {label} | {_conds(sc['week1'])} | {_conds(sc['week2'])} |"
              for label, sc in rows]
    if same:
        differ = [task for task in ("swingup", "balance") if not same[task]]
        lines += ["", "The pair trained in this run is the shipped pair bit for bit "
                  "(both actors' weights equal), so its scores are the shipped "
                  "pair's." if not differ else
                  f"This run's {' and '.join(differ)} "
                  + ("actor differs from the shipped one" if len(differ) == 1
                     else "actors differ from the shipped ones")
                  + ": the shipped pair was trained by "
                  f"`{same.get('shipped_command')}`, so another seed, budget or "
                  "kind of machine gives other bits."]
    return lines


def _raw_noise_sentence(population: dict) -> str:
    """Where the population's raw paper-noise cells score fewer plants than the
    others (`StudyConfig.raw_noise_plants`), a sentence saying so."""
    cell = next(iter(population.values()))
    raw, full = cell["paper_noise"]["n"], cell["lab"]["n"]
    return ("" if raw == full else
            f" The raw paper noise is scored on the first {raw} of the {full} "
            "plants (`StudyConfig.raw_noise_plants`).")


def _exported_sentence(recipe: str | None) -> str:
    """Which actor of each run the pair exports (`TrainConfig.actor_average`): the
    last, or the mean of its weights over the run's tail; no selection either way."""
    from jaxpole.rl import recipes
    from jaxpole.rl.train import average_start

    parts = []
    for task, c in recipes.get(recipe or recipes.DEFAULT).configs().items():
        tail = c.iterations - int(average_start(c.iterations, c.actor_average))
        parts.append(f"{task}: its last actor" if not c.actor_average else
                     f"{task}: the mean of its actor's weights over its last "
                     f"{tail} iterations (`actor_average`)")
    return (f"What each run exports, without selection (the recipe `{recipe}` of "
            "`jaxpole.rl.recipes`): " + "; ".join(parts) + ".")


def _scoring_sentence(results: dict) -> str:
    """Which integration step scored the figures (`scoring.SCORING_STEP`)."""
    from jaxpole.experiments.scoring import DT, SCORING_STEP

    return (f"Scoring: every figure below was scored on a plant integrated at "
            f"{1e3 * SCORING_STEP:g} ms (RK4 with exact stick-slip friction, "
            f"{round(DT / SCORING_STEP)} sub-steps of the {1e3 * DT:g} ms sensor "
            "sample; `jaxpole.experiments.scoring.SCORING_STEP`), whatever step a "
            "policy was trained at. Where the same trials integrated at "
            f"{1e3 * DT:g} ms give another success count, that figure follows in "
            f"brackets as *({1e3 * DT:g} ms: rate)*; the MPC has none (its cost is "
            "the planner's, not the plant's). A rate reads *success % [95 % Wilson "
            "interval] of trials*.")


def _table4(results: dict) -> list[str]:
    """Table 4 with one row per week and controller: the paper's model-based
    controller and the other `study.model_controllers` columns (the MPC), each
    built from the week's identification; the DDPG pair's rows of Table 5 beside
    them (no identification: week 2's two rows are the same policy)."""
    mb, wk2 = results["model_based"], results["week2"]
    columns = {"model_based": {"week1": mb["week1"],
                               "old_parameters": wk2["old_parameters"],
                               "reidentified": wk2["reidentified"]},
               **results.get("columns", {})}
    rl = results["rl"]["scores"]
    ddpg = {"week1": rl["week1"], "old_parameters": rl["week2"],
            "reidentified": rl["week2"]}
    weeks = (("week1", "week 1"), ("old_parameters", "week 2, old parameters"),
             ("reidentified", "week 2, re-identified"))
    lines = ["| | controller | lab sensing | paper noise | paper noise + EKF |",
             "| --- | --- | --- | --- | --- |"]
    for key, label in weeks:
        for name, cells in columns.items():
            if key in cells:
                lines.append(f"| {label} | {COLUMN_LABELS.get(name, name)} | "
                             f"{_conds(cells[key])} |")
        lines.append(f"| {label} | DDPG pair (Table 5) | {_conds(ddpg[key])} |")
    return lines


def write_report(results: dict, out_dir: str) -> str:
    """Write figures, ``results.json`` and ``report.md``; returns the report's path."""
    os.makedirs(out_dir, exist_ok=True)
    fig = {}
    ident, mb, wk2, rl = (
        results["identification"],
        results["model_based"],
        results["week2"],
        results["rl"],
    )
    fig["6"] = figures.push_fit(
        ident["push_plot"], os.path.join(out_dir, "fig6_push.png")
    )
    fig["7"] = figures.pseudo_energy(
        mb["trajectory"], os.path.join(out_dir, "fig7_pseudo_energy.png")
    )
    fig["8"] = figures.trajectory(
        mb["trajectory"],
        os.path.join(out_dir, "fig8_model_based.png"),
        "Fig. 8: model-based control (week 1, lab sensing)",
    )
    fig["9"] = figures.barrier_ablation(
        mb["trajectory"],
        mb["trajectory_no_barriers"],
        os.path.join(out_dir, "fig9_barriers.png"),
    )
    if rl.get("training"):
        fig["10"] = figures.training_curves(
            rl["training"], os.path.join(out_dir, "fig10_training.png")
        )
    if rl.get("paper"):
        fig["10_paper"] = figures.training_curves(
            {f"{task}, Table 2": t for task, t in rl["paper"]["training"].items()},
            os.path.join(out_dir, "fig10_paper_training.png"),
        )
    fig["11"] = figures.trajectory(
        rl["trajectory"],
        os.path.join(out_dir, "fig11_rl.png"),
        "Fig. 11: DDPG composite policy (week 1, lab sensing)",
    )
    fig["fmax"] = figures.f_max_sweep(
        mb["f_max_sweep"], os.path.join(out_dir, "f_max_sweep.png")
    )
    fig["pop"] = figures.population_bars(
        results["population"], os.path.join(out_dir, "population.png")
    )
    if results.get("robustness"):
        fig["maps"] = map_figures(results["robustness"], out_dir)
    with open(os.path.join(out_dir, "results.json"), "w") as f:
        json.dump(_jsonable(results), f, indent=2)

    cfg = results["config"]
    lines = [
        "# jaxpole study: model-based control versus reinforcement learning",
        "",
        "Reproduction in simulation of *Cart-Pole System: Practical Deployment of "
        "Model-Based Control Versus Reinforcement Learning*. Every number below was "
        "computed by this run (`results.json` holds them all).",
        "",
        f"Budget: {cfg['trials']} trials per cell, {cfg['population']} Table 3 plants, "
        f"seed {cfg['seed']}, RL "
        f"{'trained in this run' if rl['trained'] else 'shipped policy'}"
        + (", and the paper's Table 2 pair trained beside it" if rl.get("paper")
           else "")
        + ". "
        f"Device: {results['device']}.",
        "",
        "Scenario: week 1 is the Table 3 nominal rig; in week 2 its Coulomb friction "
        "is "
        f"x{scenario.WEEK2_COULOMB_FACTOR} and its viscous friction "
        f"x{scenario.WEEK2_VISCOUS_FACTOR}. A trial is a 20 s episode from the hanging "
        "pole (cart within +-3 cm, +-0.2 m/s). Success: the pole within 0.1 rad of "
        "upright for the final 5 s, the cart on the rail throughout "
        "(`jaxpole.evaluate`). Sensing: *lab* = encoder quantisation + small noise; "
        f"*paper noise* = Gaussian noise of variance {PAPER_NOISE_VARIANCE} on every "
        "state (Sec. 4.3); "
        "*+ EKF* = the same noise, seen through an extended Kalman filter on the "
        "controller's model (`jaxpole.controllers.make_filtered`: the identified "
        "plant for the model-based controller, trusted as the plant's own, and for "
        "the MPC, with the filter's allowance for model error; the nominal plant for "
        "the DDPG pair).",
        "",
        _scoring_sentence(results),
        "",
        "## 1. Identification (Sec. 2.2-2.3, simulated rig with lab sensing)",
        "",
        "| quantity | true | identified |",
        "| --- | --- | --- |",
        f"| [M+m, F_c, k] (friction, Eq. 12-14) | {_vec(ident['true_kp'])} | "
        f"{_vec(ident['kp'])} |",
        f"| xi = [M+m, ml, J+ml^2] (Eq. 23) | {_vec(ident['true_xi'])} | "
        f"{_vec(ident['xi'])} |",
        "",
        f"Friction status: {ident['friction_status']}; inertial status: "
        f"{ident['inertial_status']} (condition number {ident['xi_condition']:.3g}).",
        "Paper (real rig): [1.1814, 2.0417, 4.2638] and [1.1796, 0.0261, 0.0075].",
        "",
        "| route | [M+m, F_c, k] | status |",
        "| --- | --- | --- |",
    ]
    lines += [
        f"| {name} | {_vec(v['kp'])} | {v['status']} |"
        for name, v in ident["routes"].items()
    ]
    lines += ["", f"![Fig. 6]({os.path.basename(fig['6'])})", ""]
    real = results.get("real_pushes")
    if real:
        lines += [
            "Real lab pushes (`shared/data/complexpendulum`, "
            f"{', '.join(real['files'])}; status {real['status']}):",
            "",
            "| route | [M+m, F_c, k] | status |",
            "| --- | --- | --- |",
        ]
        lines += [
            f"| {name} | {_vec(v['kp'])} | {v['status']} |"
            for name, v in real["routes"].items()
        ]
        lines.append("")
    lines += [
        "## 2. Model-based control (Sec. 3; Table 4)",
        "",
        *_table4(results),
        "",
        "Paper (10 trials each on the real rig): 50 %, 0 %, 60 %.",
        "",
        "Failures (lab sensing): week 1 "
        + _failures(mb["week1"]["lab"])
        + "; week 2 old "
        + _failures(wk2["old_parameters"]["lab"])
        + "; week 2 re-identified "
        + _failures(wk2["reidentified"]["lab"])
        + ".",
        "",
        f"![Fig. 7]({os.path.basename(fig['7'])})",
        f"![Fig. 8]({os.path.basename(fig['8'])})",
        "",
        "Barriers (Fig. 9), over the week-1 trials with lab sensing: median max |x| "
        f"{mb['barriers']['with']['max_abs_x']['p50']:.3f} m with, "
        f"{mb['barriers']['without']['max_abs_x']['p50']:.3f} m without; rail hits "
        f"{mb['barriers']['with']['failure_counts']['rail_hit']} with, "
        f"{mb['barriers']['without']['failure_counts']['rail_hit']} without (of "
        f"{mb['barriers']['with']['n']}); success {_pct(mb['barriers']['with'])} with, "
        f"{_pct(mb['barriers']['without'])} without. (The simulated rail has no end "
        "stop: a trial that leaves it has failed, and its cart runs on.)",
        "",
        f"![Fig. 9]({os.path.basename(fig['9'])})",
        "",
        "| F_max [N] | "
        + " | ".join(f"{r['f_max']:g}" for r in mb["f_max_sweep"])
        + " |",
        "| --- | " + " | ".join("---" for _ in mb["f_max_sweep"]) + " |",
        "| success | "
        + " | ".join(_pct(r) for r in mb["f_max_sweep"])
        + " |",
        "",
        f"![F_max sweep]({os.path.basename(fig['fmax'])})",
        "",
        "## 3. Reinforcement learning (Sec. 4; Table 5)",
        "",
    ]
    lines += _rl_lines(rl, fig)
    lines += [
        "",
        "Paper (10 trials each on the real rig): 100 %, 100 %.",
        "",
        f"![Fig. 11]({os.path.basename(fig['11'])})",
        "",
        "## 4. Robustness over Table 3 plants",
        "",
        "| controller | lab sensing | paper noise | paper noise + EKF |",
        "| --- | --- | --- | --- |",
    ]
    for name, cond in results["population"].items():
        lines.append(f"| {name} | {_conds(cond)} |")
    lines += [
        "",
        "model_based_exact: each plant's controller built from its own true "
        "parameters; _nominal: from the nominal plant's; _identified: from the week-1 "
        "identification. The EKF's model: the plant's own parameters for "
        "model_based_exact, the nominal plant for _nominal and the DDPG pair, the "
        "week-1 identification for _identified."
        + (" rl_paper_table2: Table 2 as written (`paper_config`), at the paper's "
           "episode counts." if "rl_paper_table2" in results["population"] else "")
        + (" mpc_identified: the MPC (`jaxpole.controllers.mpc`) planning on the "
           "week-1 identification, the EKF on the same model."
           if "mpc_identified" in results["population"] else "")
        + _raw_noise_sentence(results["population"]),
        "",
        f"![population]({os.path.basename(fig['pop'])})",
        "",
    ]
    if results.get("robustness"):
        lines += ["## 5. Robustness maps: success over plant mismatch", "",
                  *robustness_lines(results["robustness"], fig["maps"]), ""]
    lines += [
        "## Timings",
        "",
        "| stage | wall time |",
        "| --- | --- |",
    ]
    lines += [f"| {k} | {v:.1f} s |" for k, v in results["timings"].items()]
    path = os.path.join(out_dir, "report.md")
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")
    return path
