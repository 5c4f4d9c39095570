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
