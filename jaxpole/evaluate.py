"""Batched evaluation: any controller on a batch of plants, one jitted call, per-episode
metrics.

Success (defined here once, for every controller alike)
------------------------------------------------------
An episode starts from the hanging pole (``[0, 0, pi, 0]`` unless ``states0`` says
otherwise) and lasts ``duration`` (20 s). It is a **success** when

1. the pole is upright, ``abs(wrap(theta)) < SUCCESS_ANGLE`` (0.1 rad), at every step
   of the final ``HOLD_TIME`` (5 s) of the episode (states at ``t >= duration - 5 s``),
2. the cart stays on the rail, ``abs(x) <= L`` (``params.rail_half_length``), at every
   step of the episode, and
3. the state stays finite.

The force is always within its bound: the rollout clips the commanded force to
``[-force_limit, force_limit]`` before applying it (actuator saturation). Commanding
beyond the bound is therefore *allowed*; it is not a failure, and the time spent
commanding beyond it is reported as ``saturation_time``.

Failure codes (``EpisodeMetrics.failure``, names in `FAILURE_NAMES`), first match wins:
5 invalid plant (a parameter outside its physical set, `jaxpole.params.is_valid`: a
plant sampled under jit from unchecked ranges, or traced under jit; every other metric
of that episode is NaN, since no number describes an unphysical plant; concrete plants
outside the set are refused before any work, as everywhere in jaxpole);
4 non-finite state or command; 1 rail hit (``abs(x) > L`` at some step); 0 success;
2 fell after reaching upright (the pole was within ``SUCCESS_ANGLE`` at some step
before the final ``HOLD_TIME`` window began, but not throughout the window); 3 never
reached upright in time (not within ``SUCCESS_ANGLE`` before the window: too slow or
never; ``time_to_upright`` tells which).

Everything numeric runs inside one ``jax.jit`` (cached on the controller's structure
and the static settings), built on `jaxpole.simulate.simulate_batch`; ``shard=True``
spreads the batch over all local devices (`jaxpole.parallel.shard_batch`).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxpole.controller import Controller
from jaxpole.dynamics import wrap_angle
from jaxpole.integrate import as_state, check_dt
from jaxpole.params import CartPoleParams, check_plant, is_valid
from jaxpole.plant import SAMPLE_PERIOD, Realism
from jaxpole.simulate import Rollout, check_controller_batch, check_key, simulate_batch

SUCCESS_ANGLE = 0.1  # [rad], upright tolerance on the wrapped angle
HOLD_TIME = 5.0  # [s], the pole must stay upright for this final stretch
DURATION = 20.0  # [s], default episode length

SUCCESS, RAIL_HIT, FELL, NEVER_UPRIGHT, NONFINITE, INVALID_PLANT = 0, 1, 2, 3, 4, 5
FAILURE_NAMES: tuple[str, ...] = (
    "success",
    "rail_hit",
    "fell_after_upright",
    "never_upright",
    "nonfinite",
    "invalid_plant",
)


@struct.dataclass
class EpisodeMetrics:
    """Per-episode metrics, every field of shape ``(B,)``.

    Attributes:
      success: bool, see the module docstring.
      time_to_upright: [s] first time the pole is within ``SUCCESS_ANGLE`` of upright
        (``inf`` if never).
      (For an invalid plant, failure code ``invalid_plant``, every float field is
      NaN and ``success`` is False.)
      max_abs_x: [m] largest ``abs(x)`` over the episode.
      final_angle_error: [rad] ``abs(wrap(theta))`` at the end of the episode.
      effort: [N^2 s] control effort ``integral F^2 dt`` of the *applied* (bounded)
        force, ``dt * sum(F_i^2)`` under the zero-order hold.
      saturation_time: [s] time during which the commanded force exceeded the bound,
        ``dt * #{i : abs(u_i) > force_limit}``.
      failure: int32 code, index into `FAILURE_NAMES` (0 = success).
    """

    success: jax.Array
    time_to_upright: jax.Array
    max_abs_x: jax.Array
    final_angle_error: jax.Array
    effort: jax.Array
    saturation_time: jax.Array
    failure: jax.Array


def hanging_states(batch: int, dtype=None) -> jax.Array:
    """``(batch, 4)`` initial states ``[0, 0, pi, 0]`` (hanging at rest)."""
    s = jnp.array([0.0, 0.0, jnp.pi, 0.0], dtype=dtype)
    return jnp.broadcast_to(s, (batch, 4))


def episode_metrics(rollout: Rollout, params: CartPoleParams, dt: float
                    ) -> EpisodeMetrics:
    """Metrics of one rollout (unbatched: ``states`` ``(N+1, 4)``); vmap for a batch.

    ``dt`` [s] is the simulation step; the hold window is the last
    ``ceil(HOLD_TIME / dt - 1e-9)`` steps plus the final state.
    """
    states = rollout.states
    n = states.shape[0] - 1
    err = jnp.abs(wrap_angle(states[:, 2]))
    upright = err < SUCCESS_ANGLE
    hold_steps = min(n, int(math.ceil(HOLD_TIME / dt - 1e-9)))
    held = jnp.all(upright[n - hold_steps:])
    reached_in_time = jnp.any(upright[: n - hold_steps + 1])
    reached = jnp.any(upright)
    first = jnp.argmax(upright)
    t_up = jnp.where(reached, first * dt, jnp.inf)
    rail = jnp.any(rollout.rail_hit)
    nonfinite = jnp.any(rollout.nonfinite)
    success = held & ~rail & ~nonfinite
    failure = jnp.where(
        nonfinite,
        NONFINITE,
        jnp.where(
            rail,
            RAIL_HIT,
            jnp.where(held, SUCCESS,
                      jnp.where(reached_in_time, FELL, NEVER_UPRIGHT)),
        ),
    ).astype(jnp.int32)
    saturated = jnp.abs(rollout.commanded) > params.force_limit
    valid = is_valid(params)

    def masked(v):
        v = jnp.asarray(v, states.dtype)
        return jnp.where(valid, v, jnp.nan)

    return EpisodeMetrics(
        success=success & valid,
        time_to_upright=masked(t_up),
        max_abs_x=masked(jnp.max(jnp.abs(states[:, 0]))),
        final_angle_error=masked(err[-1]),
        effort=masked(dt * jnp.sum(rollout.forces**2)),
        saturation_time=masked(dt * jnp.sum(saturated)),
        failure=jnp.where(valid, failure, INVALID_PLANT).astype(jnp.int32),
    )


_STATIC = ("n_steps", "dt", "method", "substeps", "friction", "batched_controller")


def _evaluate_impl(controller, params, keys, states0, realism, *, n_steps, dt,
                   method, substeps, friction, batched_controller):
    rollouts = simulate_batch(
        params, controller, states0, keys, batched_controller=batched_controller,
        n_steps=n_steps, dt=dt, method=method, substeps=substeps, friction=friction,
        realism=realism, record_observations=False,
    )
    return jax.vmap(lambda r, p: episode_metrics(r, p, dt))(rollouts, params)


_evaluate_jit = jax.jit(_evaluate_impl, static_argnames=_STATIC)


def _batch_size(params: CartPoleParams) -> int:
    shape = params.batch_shape
    if len(shape) != 1:
        raise ValueError(
            "evaluate: params must be a batch with one leading axis (B,), got batch "
            f"shape {tuple(shape)}; stack plants with jaxpole.params.stack_params or "
            "sample them with sample_params(key, n=B)"
        )
    return int(shape[0])


def rollout_bytes(batch: int, n_steps: int, dtype=None) -> int:
    """Estimated peak memory [bytes] of `evaluate` on ``batch`` episodes of
    ``n_steps`` steps: the rollouts the metrics are computed from (states
    ``(B, N+1, 4)``, commanded and applied forces ``(B, N)``, bool flags
    ``(B, N+1)``) and XLA's temporaries of the metrics (about three more values per
    step), plus the plants. Calibrated on CPU: 2048 -> 16384 episodes of 20 s
    (float32) raised the peak RSS of ``jaxpole evaluate`` by 78 KB per episode; this
    gives 78 KB. Used by the CLI to refuse a batch that cannot fit before any work."""
    item = np.dtype(dtype if dtype is not None else jnp.zeros(()).dtype).itemsize
    steps = n_steps + 1
    per_episode = (4 * steps + 2 * n_steps + 3 * steps) * item + 3 * steps + 16 * item
    return int(batch) * int(per_episode)


def _prepare(
    controller: Controller,
    params: CartPoleParams,
    key: jax.Array,
    *,
    states0=None,
    duration: float = DURATION,
    dt: float = SAMPLE_PERIOD,
    realism: Realism | None = None,
    batched_controller: bool = False,
    method: str = "rk4",
    substeps: int = 1,
    friction: str = "exact",
    shard: bool = False,
):
    """`evaluate`'s checks and placement: ``(args, static)`` for `_evaluate_jit`."""
    if not isinstance(controller, Controller):
        raise TypeError(
            f"evaluate: controller must be a jaxpole Controller, got {type(controller)}"
        )
    if not isinstance(params, CartPoleParams):
        raise TypeError(
            f"evaluate: params must be CartPoleParams, got {type(params)}"
        )
    batch = _batch_size(params)
    check_plant(params, "evaluate", batch="leading")
    if isinstance(dt, jax.core.Tracer) or isinstance(duration, jax.core.Tracer):
        raise ValueError("evaluate: dt and duration must be concrete floats (static)")
    check_dt(dt, "evaluate")
    try:
        dt = float(dt)
        duration = float(duration)
    except TypeError as err:
        raise TypeError("evaluate: dt and duration must be real numbers of seconds, "
                        f"got {type(dt).__name__} and {type(duration).__name__}"
                        ) from err
    if not (np.isfinite(duration) and duration >= HOLD_TIME):
        raise ValueError(
            f"evaluate: duration = {duration!r} s must be finite and >= HOLD_TIME = "
            f"{HOLD_TIME} s (the success window)"
        )
    n_steps = int(round(duration / dt))
    if not math.isclose(n_steps * dt, duration, rel_tol=1e-6):
        raise ValueError(
            f"evaluate: duration = {duration} s is not a whole number of dt = {dt} s"
        )
    if states0 is None:
        states0 = hanging_states(batch)
    states0 = as_state(states0, "evaluate", "states0")
    if states0.shape == (4,):
        states0 = jnp.broadcast_to(states0, (batch, 4))
    if states0.shape != (batch, 4):
        raise ValueError(
            f"evaluate: states0 must have shape ({batch}, 4) or (4,), got "
            f"{states0.shape}"
        )
    if realism is not None and not isinstance(realism, Realism):
        raise TypeError(f"evaluate: realism must be a Realism or None, got {realism!r}")
    check_controller_batch(controller, batch, batched_controller, "evaluate")
    check_key(key, "evaluate")
    keys = jax.random.split(key, batch)
    if shard:
        from jaxpole.parallel import replicate, shard_batch

        params, states0, keys = shard_batch((params, states0, keys))
        controller = (shard_batch if batched_controller else replicate)(controller)
    static = dict(n_steps=n_steps, dt=dt, method=method, substeps=substeps,
                  friction=friction, batched_controller=batched_controller)
    return (controller, params, keys, states0, realism), static


def evaluate(
    controller: Controller,
    params: CartPoleParams,
    key: jax.Array,
    *,
    states0=None,
    duration: float = DURATION,
    dt: float = SAMPLE_PERIOD,
    realism: Realism | None = None,
    batched_controller: bool = False,
    method: str = "rk4",
    substeps: int = 1,
    friction: str = "exact",
    shard: bool = False,
) -> EpisodeMetrics:
    """Run ``controller`` on every plant of ``params`` and score each episode.

    Args:
      controller: any `Controller`; with ``batched_controller=True`` its data carry the
        batch axis (one controller per plant, e.g. built from each plant's parameters).
      params: `CartPoleParams` batch, leaves of shape ``(B,)`` (a plant with shape-()
        leaves is not accepted; stack it). Concrete plants outside the physical set
        are refused (ValueError naming the field, its value and the batch index);
        under jit an element outside it (`jaxpole.params.is_valid`) is scored
        ``invalid_plant`` with NaN metrics.
      key: PRNG key, split into one key per episode (sensor noise, stochastic
        controllers). Same key, same metrics, bit for bit.
      states0: ``(B, 4)`` or ``(4,)`` initial states; default hanging ``[0, 0, pi, 0]``.
      duration: episode length [s] (static; ``round(duration/dt)`` steps, >= HOLD_TIME).
      dt: simulation step [s] (static Python float; the controller's ``period`` must be
        a whole multiple).
      realism: optional `jaxpole.plant.Realism` (sensor noise, quantisation, delay).
      method, substeps, friction: integrator settings (static), default RK4 with the
        exact stick-slip friction of Eq. (5).
      shard: place the batch on all local devices (B divisible by the device count)
        so the one jitted call uses every CPU core.
    Returns:
      `EpisodeMetrics` with ``(B,)`` fields. One jit, compiled once per controller
      structure, batch size and static settings.
    """
    args, static = _prepare(
        controller, params, key, states0=states0, duration=duration, dt=dt,
        realism=realism, batched_controller=batched_controller, method=method,
        substeps=substeps, friction=friction, shard=shard,
    )
    return _evaluate_jit(*args, **static)


def compile_evaluation(controller: Controller, params: CartPoleParams,
                       key: jax.Array, **kwargs):
    """`evaluate` split into its compilation and its run (for progress messages).

    Takes `evaluate`'s arguments; returns ``run``, a function of no arguments giving
    the same `EpisodeMetrics` as ``evaluate(controller, params, key, **kwargs)``.
    The XLA compilation happens here (ahead of time), so timing this call times the
    compile and timing ``run()`` the evaluation itself.
    """
    args, static = _prepare(controller, params, key, **kwargs)
    compiled = _evaluate_jit.lower(*args, **static).compile()
    return lambda: compiled(*args)


Z95 = 1.959963984540054  # standard normal quantile 0.975: two-sided 95 %


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (default 95 %).

    With ``p = successes / n``: centre ``(p + z^2/2n) / (1 + z^2/n)``, half width
    ``z sqrt(p(1-p)/n + z^2/4n^2) / (1 + z^2/n)`` (Wilson 1927). Unlike the normal
    approximation it stays inside [0, 1] and is not empty at 0 or n successes.
    Returns ``(nan, nan)`` for ``n == 0``.
    """
    if n <= 0:
        return math.nan, math.nan
    if not 0 <= successes <= n:
        raise ValueError(f"wilson_interval: successes = {successes} not in [0, {n}]")
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def summarize(metrics: EpisodeMetrics) -> dict:
    """Host-side summary of a batch of `EpisodeMetrics` (plain Python numbers).

    Returns a dict with ``n``, ``success_rate``, ``success_ci95`` (the 95 % Wilson
    interval, `wilson_interval`), ``failure_counts`` (name -> count, every name of
    `FAILURE_NAMES`), and for each of ``time_to_upright`` (finite values only;
    ``n_reached`` counts them), ``max_abs_x``, ``final_angle_error``, ``effort``,
    ``saturation_time``: a dict of ``mean``, ``p05``, ``p50``, ``p90``, ``p95``,
    ``max`` over the finite values (NaN when there are none; invalid plants' NaN
    metrics are left out).
    """
    m = jax.tree_util.tree_map(np.asarray, metrics)
    n = int(m.success.shape[0])
    out: dict = {"n": n, "success_rate": float(np.mean(m.success)) if n else math.nan}
    out["success_ci95"] = list(wilson_interval(int(np.sum(m.success)), n))
    out["failure_counts"] = {
        name: int(np.sum(m.failure == i)) for i, name in enumerate(FAILURE_NAMES)
    }

    def stats(v):
        v = np.asarray(v, dtype=float)
        v = v[np.isfinite(v)]
        if v.size == 0:
            return {k: math.nan for k in ("mean", "p05", "p50", "p90", "p95", "max")}
        p05, p50, p90, p95 = np.percentile(v, [5, 50, 90, 95])
        return {"mean": float(v.mean()), "p05": float(p05), "p50": float(p50),
                "p90": float(p90), "p95": float(p95), "max": float(v.max())}

    out["n_reached"] = int(np.sum(np.isfinite(m.time_to_upright)))
    for field in ("time_to_upright", "max_abs_x", "final_angle_error", "effort",
                  "saturation_time"):
        out[field] = stats(getattr(m, field))
    return out
