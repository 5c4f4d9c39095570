"""The study's figures (the paper's Figs. 6-11 and the ablations), as PNG files.

Each function takes the data `jaxpole.experiments.study` returns and a path; matplotlib
runs headless (Agg).
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

_STATE_LABELS = ("x [m]", "x_dot [m/s]", "theta [rad]", "theta_dot [rad/s]")


def _save(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def push_fit(data: dict, path: str) -> str:
    """Fig. 6: measured cart position of one push and the two routes' fits."""
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.plot(data["t"], data["x"], "b-", lw=2, label="measured (simulated rig)")
    ax.plot(data["t"], data["x_tf"], "r--", label="transfer function (p1, p2)")
    ax.plot(data["t"], data["x_cf"], "k:", lw=2, label="curve fit (p3, p4)")
    ax.set(
        xlabel="t [s]",
        ylabel="x [m]",
        title=f"Fig. 6: push of F_in = {data['force']:.1f} N",
    )
    ax.legend()
    return _save(fig, path)


def _unwrap(theta):
    return (np.asarray(theta) + np.pi) % (2 * np.pi) - np.pi


def trajectory(traj: dict, path: str, title: str) -> str:
    """Figs. 8 and 11: the four states and the force of one episode."""
    t, s = traj["t"], traj["states"]
    fig, axes = plt.subplots(5, 1, figsize=(7, 8), sharex=True)
    for i, ax in enumerate(axes[:4]):
        y = _unwrap(s[:, i]) if i == 2 else s[:, i]
        ax.plot(t, y, lw=1)
        ax.set_ylabel(_STATE_LABELS[i])
        ax.grid(alpha=0.3)
    lim = traj["rail_half_length"]
    axes[0].axhline(lim, color="r", ls="--", lw=0.8)
    axes[0].axhline(-lim, color="r", ls="--", lw=0.8)
    axes[4].plot(t[:-1], traj["force"], lw=0.8)
    axes[4].set(ylabel="F [N]", xlabel="t [s]")
    axes[0].set_title(title)
    return _save(fig, path)


def pseudo_energy(traj: dict, path: str) -> str:
    """Fig. 7: the pseudo-energy E_p (Eq. 28) during swing-up."""
    fig, ax = plt.subplots(figsize=(6, 3.4))
    ax.plot(traj["t"], traj["pseudo_energy"])
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set(xlabel="t [s]", ylabel="E_p [J]", title="Fig. 7: pseudo-energy (Eq. 28)")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def barrier_ablation(with_b: dict, without_b: dict, path: str) -> str:
    """Fig. 9: cart position and velocity with and without the barrier terms."""
    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for traj, label, style in (
        (with_b, "with LBFs (Eq. 33)", "b-"),
        (without_b, "without LBFs (Eq. 30)", "r-"),
    ):
        axes[0].plot(traj["t"], traj["states"][:, 0], style, lw=1, label=label)
        axes[1].plot(traj["t"], traj["states"][:, 1], style, lw=1, label=label)
    lim = with_b["rail_half_length"]
    for sign in (1, -1):
        axes[0].axhline(sign * lim, color="k", ls="--", lw=0.8)
    axes[0].set(ylabel="x [m]", title="Fig. 9: swing-up with and without barriers")
    axes[1].set(ylabel="x_dot [m/s]", xlabel="t [s]")
    axes[0].legend()
    return _save(fig, path)


def training_curves(training: dict, path: str) -> str:
    """Fig. 10: mean episode return per training chunk, both agents."""
    fig, axes = plt.subplots(
        1, len(training), figsize=(5 * len(training), 3.4), squeeze=False
    )
    for ax, (task, info) in zip(axes[0], training.items(), strict=True):
        curves = info.get("curves", {})
        if curves:
            ax.plot(curves["env_steps"], curves["mean_return"], "b-")
            ax.set(xlabel="environment steps", ylabel="mean episode return")
        ax.set_title(f"Fig. 10: {task} agent")
        ax.grid(alpha=0.3)
    return _save(fig, path)


def f_max_sweep(rows: list[dict], path: str) -> str:
    """Success rate of the model-based controller against F_max."""
    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    ax.plot([r["f_max"] for r in rows], [100 * r["success_rate"] for r in rows], "o-")
    ax.set(
        xlabel="F_max [N]",
        ylabel="success [%]",
        ylim=(-5, 105),
        title="Model-based: success against F_max",
    )
    ax.grid(alpha=0.3)
    return _save(fig, path)


def population_bars(population: dict, path: str) -> str:
    """Success rate over Table 3 plants, per controller and sensing condition."""
    names = list(population)
    conds = list(next(iter(population.values())))
    width = 0.8 / len(conds)
    fig, ax = plt.subplots(figsize=(7.5, 3.8))
    x = np.arange(len(names))
    for j, cond in enumerate(conds):
        ax.bar(
            x + j * width,
            [100 * population[n][cond]["success_rate"] for n in names],
            width,
            label=cond,
        )
    ax.set_xticks(x + width * (len(conds) - 1) / 2, names, rotation=15)
    ax.set(ylabel="success [%]", ylim=(0, 105), title="Table 3 plants")
    ax.legend()
    return _save(fig, path)


_MAP_LABELS = {
    "cart_mass": "cart mass M [kg]",
    "pole_mass": "pole mass m [kg]",
    "pole_com": "pole length l [m]",
    "coulomb_friction": "Coulomb friction F_c [N]",
    "viscous_friction": "viscous friction k [N s/m]",
}


def _edges(values) -> np.ndarray:
    """Cell edges around grid values (midpoints, the ends mirrored)."""
    v = np.asarray(values, dtype=float)
    if v.size == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])


def robustness_maps(maps: dict, path: str, *, spans: dict | None = None,
                    models: dict | None = None, title: str = "") -> str:
    """One pair of parameters, the controllers side by side: success [%] per cell.

    ``maps``: controller name -> `jaxpole.experiments.robustness.robustness_map`
    result (the same axes in every one). ``spans``: field -> ``(low, high)`` drawn
    as a dashed magenta box (Table 3's range). ``models``: controller name -> ``{field:
    value}`` of the model it was built from, drawn as a cross.
    """
    names = list(maps)
    first = maps[names[0]]
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names) + 0.8, 3.8),
                             squeeze=False, sharey=True, layout="constrained")
    xe, ye = _edges(first["x_values"]), _edges(first["y_values"])
    mesh = None
    for ax, name in zip(axes[0], names, strict=True):
        m = maps[name]
        rate = 100 * np.asarray(m["success_rate"], dtype=float)
        mesh = ax.pcolormesh(xe, ye, rate, vmin=0, vmax=100, cmap="viridis",
                             shading="flat")
        for i, y in enumerate(m["y_values"]):
            for j, x in enumerate(m["x_values"]):
                ax.text(x, y, f"{rate[i, j]:.0f}", ha="center", va="center",
                        fontsize=7, color="w" if rate[i, j] < 60 else "k")
        if spans and m["x"] in spans and m["y"] in spans:
            (x0, x1), (y0, y1) = spans[m["x"]], spans[m["y"]]
            ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], "m--", lw=1.4)
        point = (models or {}).get(name)
        if point and m["x"] in point and m["y"] in point:
            ax.plot(point[m["x"]], point[m["y"]], "rx", ms=9, mew=2)
        overall = m["overall"]
        ax.set_title(f"{name}: {100 * overall['success_rate']:.0f} % of "
                     f"{overall['n']}", fontsize=9)
        ax.set_xlabel(_MAP_LABELS.get(m["x"], m["x"]))
    axes[0][0].set_ylabel(_MAP_LABELS.get(first["y"], first["y"]))
    fig.colorbar(mesh, ax=axes[0].tolist(), label="success [%]", shrink=0.9)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
