"""Score an exported DDPG pair on an independent plant implementation (NumPy).

Nothing of jaxpole's simulator is used: the plant is `jaxpole.testing.numpy_plant`
(NumPy only; Eq. (4) in closed form, the smooth friction law ``k v + F_c tanh(v /
0.01)``), integrated by RK4 with a fine step (``--substeps`` per 0.02 s control
period, default 20: 1 ms); the actors run as plain NumPy (dense, LayerNorm, ReLU,
tanh) on the observation history, the composite switches to the balancer at
``|theta| <`` `jaxpole.controller.SWITCH_ANGLE`, and the sensor noise (lab:
`numpy_plant.measure_lab`, the rig's encoder quantisation plus noise; ``none``) is
drawn by NumPy's own generator. Only the plants are jaxpole's: the same Table-3 draws
as `jaxpole.rl.evaluate_pair` (key 123), so the two scores differ only by the
implementation. Success is `jaxpole.evaluate`'s definition: upright within 0.1 rad
at every control sample of the last 5 s of 20 s, never beyond the rail.

    .venv/bin/python eval/rl_independent.py [--dir jaxpole/policies] [--n 1000] \
        [--sensing lab]

Prints the success rate with its 95 % Wilson interval.
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np

from jaxpole.controller import SWITCH_ANGLE
from jaxpole.evaluate import wilson_interval
from jaxpole.testing.numpy_plant import features, measure_lab, rk4_batch, wrap

PERIOD = 0.02  # [s] the policies' control period


def load(prefix):
    with np.load(prefix + ".npz") as z:
        w = {k: z[k].astype(np.float64) for k in z.files}
    with open(prefix + ".json") as f:
        meta = json.load(f)
    return w, meta


def actor(w, meta, obs):
    """``obs (N, 5 k)`` -> normalised action (N,)."""
    scale = np.tile(np.asarray(meta.get("obs_scale", [5, 1, 1, 1, 0.1])),
                    int(meta.get("obs_history", 1)))
    h = obs * scale
    layers = len(meta.get("hidden", [128, 200]))
    for i in range(layers):
        h = h @ w[f"params/Dense_{i}/kernel"] + w[f"params/Dense_{i}/bias"]
        if meta.get("layer_norm"):
            mu = h.mean(-1, keepdims=True)
            var = ((h - mu) ** 2).mean(-1, keepdims=True)
            h = (h - mu) / np.sqrt(var + 1e-6)
            h = h * w[f"params/LayerNorm_{i}/scale"] + w[f"params/LayerNorm_{i}/bias"]
        h = np.maximum(h, 0.0)
    out = h @ w[f"params/Dense_{layers}/kernel"] + w[f"params/Dense_{layers}/bias"]
    return np.tanh(out[:, 0])


def score(swing, balance, plants, sensing="lab", substeps=20, seconds=20.0,
          seed=0):
    """Success (N,) bool of the composite on ``plants`` (dict of (N,) arrays)."""
    (ws, ms), (wb, mb) = swing, balance
    n = len(plants["cart_mass"])
    rng = np.random.default_rng(seed)
    k = max(int(ms.get("obs_history", 1)), int(mb.get("obs_history", 1)))
    s = np.tile(np.array([0.0, 0.0, np.pi, 0.0]), (n, 1))
    hist = None
    steps = int(round(seconds / PERIOD))
    hold = int(round(5.0 / PERIOD))
    upright = np.zeros((steps, n), bool)
    rail = np.zeros(n, bool)
    h = PERIOD / substeps
    for t in range(steps):
        y = measure_lab(s, rng) if sensing == "lab" else s.copy()
        frame = features(y)
        hist = np.tile(frame, (1, k)) if hist is None else np.concatenate(
            [frame, hist[:, :-5]], axis=1)
        kb, ks = int(mb.get("obs_history", 1)), int(ms.get("obs_history", 1))
        a_s = actor(ws, ms, hist[:, : 5 * ks]) * float(ms.get("force_limit", 6.0))
        a_b = actor(wb, mb, hist[:, : 5 * kb]) * float(mb.get("force_limit", 6.0))
        force = np.where(np.abs(wrap(y[:, 2])) < SWITCH_ANGLE, a_b, a_s)
        force = np.clip(force, -plants["force_limit"], plants["force_limit"])
        for _ in range(substeps):
            s = rk4_batch(plants, s, force, h, "smooth")
            rail |= np.abs(s[:, 0]) > plants["rail_half_length"]
        upright[t] = np.abs(wrap(s[:, 2])) < 0.1
    return upright[steps - hold:].all(axis=0) & ~rail


def table3_plants(n, seed=123):
    """The plants of `jaxpole.rl.evaluate_pair` (same key) as NumPy arrays."""
    import jax

    from jaxpole.params import sample_params

    kp, _ = jax.random.split(jax.random.key(seed))
    p = sample_params(kp, n=n)
    names = ("cart_mass", "pole_mass", "pole_com", "pole_inertia", "gravity",
             "coulomb_friction", "viscous_friction", "force_limit",
             "rail_half_length")
    return {k: np.broadcast_to(np.asarray(getattr(p, k), np.float64), (n,))
            for k in names}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dir", default=os.path.join(os.path.dirname(__file__), "..",
                                                  "jaxpole", "policies"))
    ap.add_argument("--swingup", default=None)
    ap.add_argument("--balance", default=None)
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--sensing", choices=("lab", "none"), default="lab")
    ap.add_argument("--substeps", type=int, default=20)
    a = ap.parse_args(argv)
    swing = load(a.swingup or os.path.join(a.dir, "swingup"))
    bal = load(a.balance or os.path.join(a.dir, "balance"))
    ok = score(swing, bal, table3_plants(a.n), a.sensing, a.substeps)
    lo, hi = wilson_interval(int(ok.sum()), a.n)
    print(json.dumps(dict(success=int(ok.sum()), n=a.n, rate=float(ok.mean()),
                          wilson95=[round(lo, 4), round(hi, 4)], sensing=a.sensing,
                          substeps=a.substeps)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
