"""Hand-over states of a composite controller: where the swing-up agent delivers the
pole to the balancing agent.

`arrival_states` runs the composite (`jaxpole.rl.policy.make_composite`) from the
hanging pole on Table-3 plants and returns the true state ``[x, x_dot, theta,
theta_dot]`` at every control sample where ``abs(theta)`` enters the balancing region
(``< threshold``) from outside, first entries and re-entries after a fall alike. A
balancing agent trained from these states (``TrainConfig.start_states``) practises
the catches the composite asks of it, rather than the uniform box of Sec. 5.3.1::

    python -m jaxpole.rl.arrivals SWINGUP_PREFIX BALANCE_PREFIX OUT.npy [--n 2000]

Use a key other than the scoring key (123) and the validation key (2024).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxpole.dynamics import wrap_angle
from jaxpole.evaluate import hanging_states
from jaxpole.params import sample_params
from jaxpole.simulate import simulate_batch


def arrival_states(
    composite, key: jax.Array, *, n: int = 2000, duration: float = 20.0,
    threshold: float = 0.17,
) -> np.ndarray:
    """``(K, 4)`` states at the region entries of ``composite`` on ``n`` plants.

    The rollout runs at the policy's period (0.02 s) with exact sensing; theta is
    wrapped to ``[-pi, pi)``. Entries are the samples ``k >= 1`` with
    ``abs(theta_k) < threshold <= abs(theta_{k-1})``.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n!r}")
    period = composite.period if composite.period is not None else 0.02
    kp, ke = jax.random.split(key)
    plants = sample_params(kp, n=n)
    steps = int(round(duration / period))
    rollout = simulate_batch(
        plants, composite, hanging_states(n), jax.random.split(ke, n),
        n_steps=steps, dt=float(period),
    )
    states = np.asarray(rollout.states, dtype=np.float64)
    states[..., 2] = np.asarray(wrap_angle(jnp.asarray(states[..., 2])))
    inside = np.abs(states[..., 2]) < threshold
    entries = inside[:, 1:] & ~inside[:, :-1]
    return states[:, 1:][entries].astype(np.float32)


def main(argv=None) -> int:
    import argparse

    from jaxpole.rl.policy import controller_from_files, make_composite

    ap = argparse.ArgumentParser(prog="python -m jaxpole.rl.arrivals")
    ap.add_argument("swingup", help="exported swing-up actor (path prefix)")
    ap.add_argument("balance", help="exported balancing actor (path prefix)")
    ap.add_argument("out", help="where to write the (K, 4) states (.npy)")
    ap.add_argument("--n", type=int, default=2000, help="plants (default 2000)")
    ap.add_argument("--seed", type=int, default=7, help="plant/noise key (default 7)")
    a = ap.parse_args(argv)
    comp = make_composite(
        controller_from_files(a.swingup), controller_from_files(a.balance)
    )
    s = arrival_states(comp, jax.random.key(a.seed), n=a.n)
    np.save(a.out, s)
    q = np.percentile(np.abs(s), [50, 90], axis=0).round(3).tolist()
    print(f"{len(s)} entries from {a.n} plants; |state| median {q[0]}, p90 {q[1]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
