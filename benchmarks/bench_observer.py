"""Cost of the extended Kalman filter (`jaxpole.controllers.observer`) beside the same
filter written with ``jnp.matmul`` and ``jnp.linalg.solve`` (the textbook form), and
beside the plant step alone, in the same process: ``--plants`` filters (default 512,
the recipe's validation batch) under vmap, ``--steps`` samples in one ``lax.scan``.

    .venv/bin/python benchmarks/bench_observer.py [--plants 512] [--steps 500] \\
        [--json out]

Compile time is excluded (one warm-up call each); medians of ``--repeats``. The two
filters' covariances are checked to agree before anything is timed.
"""

from jaxpole.parallel import use_all_cpu_cores

use_all_cpu_cores()

import argparse  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from common import device_report, entry, median_time, write_json  # noqa: E402

from jaxpole.controllers.observer import (  # noqa: E402
    NOMINAL_MODEL,
    acceleration_covariance,
    measurement_covariance,
    predict,
    update,
)
from jaxpole.dynamics import wrap_angle  # noqa: E402
from jaxpole.integrate import step  # noqa: E402
from jaxpole.params import nominal  # noqa: E402
from jaxpole.plant import paper_sensor_noise  # noqa: E402

H = 0.01  # [s]
FORCE = 0.5  # [N]
FRICTION = {k: NOMINAL_MODEL[k] for k in ("friction", "smoothing")}


def textbook_step(model, q, r, x, cov, y):
    """(F1)-(F6) with dense matmul and solve: the baseline."""
    def f(s):
        return step(model, s, FORCE, H, **FRICTION)

    prior, jac = f(x), jax.jacfwd(f)(x)
    prior_cov = jac @ cov @ jac.T + q
    nu = (y - prior).at[2].set(wrap_angle(y[2] - prior[2]))
    gain = jnp.linalg.solve(prior_cov + r, prior_cov).T
    keep = jnp.eye(4) - gain
    return prior + gain @ nu, keep @ prior_cov @ keep.T + gain @ r @ gain.T


def library_step(model, q, r, x, cov, y):
    prior, prior_cov = predict(model, x, cov, FORCE, H, q, **FRICTION)
    return update(prior, prior_cov, y, r)


def plant_step(model, q, r, x, cov, y):
    return step(model, x, FORCE, H, **FRICTION), cov


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--plants", type=int, default=512)
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    model = nominal()
    q = acceleration_covariance(3.0, 12.0, H)
    r = measurement_covariance(paper_sensor_noise())
    x0 = jnp.tile(jnp.array([0.0, 0.0, 3.0, 0.0]), (a.plants, 1))
    cov0 = jnp.tile(r, (a.plants, 1, 1))
    ys = x0 + 0.1 * jax.random.normal(jax.random.key(0), (a.steps, a.plants, 4))

    def runner(one):
        batched = jax.vmap(lambda x, c, y: one(model, q, r, x, c, y))

        def scan(x, c):
            return jax.lax.scan(lambda carry, y: (batched(*carry, y), None),
                                (x, c), ys)[0]

        return jax.jit(scan)

    runs = {name: runner(fn) for name, fn in (("library", library_step),
                                               ("textbook", textbook_step),
                                               ("plant", plant_step))}
    out = {name: jax.block_until_ready(run(x0, cov0)) for name, run in runs.items()}
    np.testing.assert_allclose(out["library"][1], out["textbook"][1], rtol=1e-3,
                               atol=1e-6)
    times = {name: median_time(lambda run=run: jax.block_until_ready(run(x0, cov0)),
                               a.repeats) for name, run in runs.items()}
    rate = {name: a.plants * a.steps / t for name, t in times.items()}
    print(device_report())
    for name, t in times.items():
        print(f"{name}: {t:.3f} s for {a.plants} x {a.steps} samples "
              f"({rate[name]:.3g} samples/s)")
    print(f"library / textbook: {rate['library'] / rate['textbook']:.2f}x; "
          f"a filter sample costs {times['library'] / times['plant']:.1f} plant steps")
    write_json(a.json, [
        entry(f"ekf_{a.plants}_filters", rate["library"], "samples/s",
              "the same filter with jnp.matmul + jnp.linalg.solve",
              rate["textbook"]),
        entry(f"ekf_{a.plants}_filters_vs_plant_step", rate["library"], "samples/s",
              "one RK4 plant step", rate["plant"]),
    ])


if __name__ == "__main__":
    main()
