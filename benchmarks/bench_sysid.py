"""System-identification benchmark: 1024 experiments in one jitted call vs SciPy loops.

Friction (Sec. 2.2): E independent experiments (plants sampled from Table 3), six
pushes of 3-6 N each, realistic sensing. JAX: `identify_friction_arrays` vmapped over
the experiments, one jitted call (``--shard``: the batch sharded over all CPU
devices). Baseline,
same process: the same two routes written plainly with NumPy/SciPy, looped over
experiments and pushes: ``scipy.optimize.curve_fit`` of Eq. (10) (route 2),
``numpy.linalg.lstsq`` of the integral equation (route 1) and of Eq. (12)-(14). Both
run the paper's routes (no pole correction) in float64; a second JAX figure adds the
pole-corrected routes.

Inertial (Sec. 2.3): E swings of 200 samples; JAX `identify_inertial_arrays` vmapped
and jitted vs the same regression (exact discretisation) in NumPy, looped, solved with
``numpy.linalg.lstsq``.

Compile time is measured apart (first call); steady state is the median of
``--repeats`` calls after ``block_until_ready``. The baselines are timed on
``--baseline-n`` experiments and scaled to E (they are loops: time is linear in E).

    nice -n 10 .venv/bin/python benchmarks/bench_sysid.py --json benchmarks/results.json
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from jaxpole.parallel import use_all_cpu_cores  # noqa: E402

use_all_cpu_cores()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from common import (  # noqa: E402
    device_report,
    entry,
    first_and_median_time,
    write_json,
)
from scipy.optimize import curve_fit  # noqa: E402

from jaxpole.parallel import shard_batch  # noqa: E402
from jaxpole.params import sample_params  # noqa: E402
from jaxpole.sysid import (  # noqa: E402
    PAPER_PUSH_FORCES,
    identify_friction_arrays,
    push_experiment,
    realistic_sensing,
    swing_experiment,
)
from jaxpole.sysid.inertial import identify_inertial_arrays  # noqa: E402

# ------------------------------------------------------------------ NumPy/SciPy


def _eq10(t, x0, p3, p4):
    return x0 + p3 * (t - (1.0 - np.exp(-p4 * t)) / p4)


def scipy_friction(t, x, force, mask):
    """Both routes for one experiment, plainly: curve_fit and lstsq per push."""
    p12, p34 = [], []
    for i in range(t.shape[0]):
        m = mask[i] > 0
        tau = t[i, m] - t[i, 0]
        xi_ = x[i, m]
        inc = 0.5 * np.diff(tau) * (xi_[1:] + xi_[:-1])
        ix = np.concatenate([[0.0], np.cumsum(inc)])
        a = np.stack([np.ones_like(tau), tau, 0.5 * tau**2, -ix], axis=1)
        coef = np.linalg.lstsq(a, xi_, rcond=None)[0]
        p2 = coef[3]
        p12.append((coef[2] / force[i], p2))
        popt, _ = curve_fit(_eq10, tau, xi_, p0=(coef[0], coef[2] / p2, p2))
        p34.append((popt[1], popt[2]))
    p12, p34 = np.array(p12), np.array(p34)
    one, zero = np.ones_like(force), np.zeros_like(force)
    out = []
    for row1 in (
        np.stack([p12[:, 0] * force, one, zero], 1),
        np.stack([zero, one, p34[:, 0]], 1),
    ):
        pb = p12[:, 1] if row1[0, 0] != 0 else p34[:, 1]
        a = np.concatenate([row1, np.stack([pb, zero, -one], 1)])
        b = np.concatenate([force, zero])
        out.append(np.linalg.lstsq(a, b, rcond=None)[0])
    return np.array(out)  # (2 routes, 3)


def numpy_inertial(t, s, f, coulomb, viscous, lam=10.0):
    h = t[1] - t[0]
    a = lam * h
    decay = np.exp(-a)
    zoh = -np.expm1(-a) / lam
    w0 = (-np.expm1(-a) - a * np.exp(-a)) / (lam**2 * h)
    w1 = zoh - w0
    xd, th, thd = s[:, 1], s[:, 2], s[:, 3]
    c, sn = np.cos(th), np.sin(th)
    z = np.zeros_like(xd)
    A = np.stack([np.stack([xd, thd * c, z], -1), np.stack([z, xd * c, thd], -1)], 1)
    B = np.stack(
        [
            np.stack([lam * xd, lam * thd * c, z], -1),
            np.stack([z, lam * xd * c + 9.81 * sn - xd * thd * sn, lam * thd], -1),
        ],
        1,
    )
    held = np.stack([f - coulomb * np.sign(xd), z], -1)
    smooth = np.stack([-viscous * xd, z], -1)
    sg = np.sign(xd)
    ib, ic = np.zeros((2, 3)), np.zeros(2)
    a_ref, t_ref = A[0], t[0]
    rows, rhs = [], []
    for k in range(1, t.shape[0]):
        ib = decay * ib + w0 * B[k - 1] + w1 * B[k]
        ic = decay * ic + zoh * held[k - 1] + w0 * smooth[k - 1] + w1 * smooth[k]
        if coulomb > 0 and (sg[k] != sg[k - 1] or sg[k] == 0):
            ib, ic, a_ref, t_ref = np.zeros((2, 3)), np.zeros(2), A[k], t[k]
        if t[k] - t_ref >= 1.0 / lam:
            rows.append(A[k] - np.exp(-lam * (t[k] - t_ref)) * a_ref - ib)
            rhs.append(ic.copy())
    H = np.concatenate(rows)
    F = np.concatenate(rhs)
    return np.linalg.lstsq(H, F, rcond=None)[0]


# --------------------------------------------------------------------------- main


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=1024, help="experiments (default 1024)")
    ap.add_argument(
        "--baseline-n",
        type=int,
        default=128,
        help="experiments the looped baselines are timed on",
    )
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument(
        "--shard",
        action="store_true",
        help="shard the batch over all CPU devices (default: one device)",
    )
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    print(device_report())
    n, nb = args.n, min(args.baseline_n, args.n)
    key = jax.random.PRNGKey(0)
    plants = sample_params(key, n=n)
    keys = jax.random.split(jax.random.fold_in(key, 1), n)
    forces = jnp.array(PAPER_PUSH_FORCES)
    sim = jax.jit(
        jax.vmap(
            lambda p, k: push_experiment(p, forces, k, sensing=realistic_sensing())
        )
    )
    d = jax.block_until_ready(sim(plants, keys))
    truth = np.stack(
        [
            np.asarray(plants.cart_mass + plants.pole_mass),
            np.asarray(plants.coulomb_friction),
            np.asarray(plants.viscous_friction),
        ],
        1,
    )
    entries = []

    # ---- friction
    paper = jax.jit(jax.vmap(lambda t, x, f, m: identify_friction_arrays(t, x, f, m)))
    corrected = jax.jit(jax.vmap(identify_friction_arrays))
    place = shard_batch if args.shard else (lambda tree: tree)
    args_p = place((d.t, d.x, d.force, d.mask))
    args_c = place((d.t, d.x, d.force, d.mask, d.theta))
    comp_p, run_p = first_and_median_time(lambda: paper(*args_p), args.repeats)
    comp_c, run_c = first_and_median_time(lambda: corrected(*args_c), args.repeats)
    res_p = paper(*args_p)
    res_c = corrected(*args_c)
    host = jax.device_get((d.t, d.x, d.force, d.mask))
    t0 = time.perf_counter()
    base = [scipy_friction(*(a[i] for a in host)) for i in range(nb)]
    base_time = (time.perf_counter() - t0) * n / nb
    base = np.array(base)
    jax_cf = np.asarray(res_p.curve_fit.kp)[:nb]
    jax_tf = np.asarray(res_p.transfer_function.kp)[:nb]
    agree = max(
        np.abs(jax_cf / base[:, 1] - 1).max(), np.abs(jax_tf / base[:, 0] - 1).max()
    )
    err_c = np.abs(np.asarray(res_c.kp) / truth - 1)
    err_p = np.abs(np.asarray(res_p.curve_fit.kp) / truth - 1)
    print(f"friction, {n} experiments x 6 pushes (paper's two routes):")
    print(
        f"  jax   compile {comp_p:.2f} s, run {run_p * 1e3:.1f} ms "
        f"({n / run_p:.0f} experiments/s)"
    )
    print(
        f"  scipy curve_fit + lstsq loop {base_time:.2f} s "
        f"(timed on {nb}, scaled) -> ratio {base_time / run_p:.1f}x"
    )
    print(f"  jax vs scipy estimates: max relative difference {agree:.2e}")
    print(
        f"  with pole correction: compile {comp_c:.2f} s, run {run_c * 1e3:.1f} ms;"
        f" median |error| vs truth {np.median(err_c):.2e} (paper route "
        f"{np.median(err_p):.2e}), max {err_c.max():.2e}, status ok "
        f"{np.mean(np.asarray(res_c.status) == 0):.3f}"
    )
    entries.append(
        entry(
            "sysid_friction_1024",
            n / run_p,
            "experiments/s",
            "scipy curve_fit+lstsq loop",
            n / base_time,
        )
    )
    entries.append(
        entry(
            "sysid_friction_corrected_1024",
            n / run_c,
            "experiments/s",
            "scipy curve_fit+lstsq loop (paper routes only)",
            n / base_time,
        )
    )

    # ---- inertial
    swing = jax.jit(
        jax.vmap(lambda p, k: swing_experiment(p, k, sensing=realistic_sensing()))
    )
    s = jax.block_until_ready(swing(plants, keys))
    fit = jax.jit(
        jax.vmap(
            lambda t, st, f, c, v: identify_inertial_arrays(
                t, st, f, coulomb=c, viscous=v
            )
        )
    )
    args_i = place((s.t, s.measured, s.force, s.coulomb, s.viscous))
    comp_i, run_i = first_and_median_time(lambda: fit(*args_i), args.repeats)
    res_i = fit(*args_i)
    hs = jax.device_get((s.t, s.measured, s.force, s.coulomb, s.viscous))
    t0 = time.perf_counter()
    base_i = np.array([numpy_inertial(*(a[i] for a in hs)) for i in range(nb)])
    base_i_time = (time.perf_counter() - t0) * n / nb
    agree_i = np.abs(np.asarray(res_i.xi)[:nb] / base_i - 1).max()
    print(f"inertial, {n} swings x 200 samples:")
    print(f"  jax   compile {comp_i:.2f} s, run {run_i * 1e3:.1f} ms")
    print(
        f"  numpy loop + lstsq {base_i_time:.2f} s (timed on {nb}, scaled) -> "
        f"ratio {base_i_time / run_i:.1f}x; max relative difference {agree_i:.2e}"
    )
    entries.append(
        entry(
            "sysid_inertial_1024",
            n / run_i,
            "experiments/s",
            "numpy loop + lstsq",
            n / base_i_time,
        )
    )
    write_json(args.json, entries)
    return entries


if __name__ == "__main__":
    main()
