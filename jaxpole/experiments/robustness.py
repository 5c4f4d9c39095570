"""Robustness maps: a controller's success over a 2-D grid of plant mismatch.

A map fixes a controller (built from its own model, e.g. the nominal plant) and varies
two fields of the plant it is scored on, over a grid that spans Table 3's range and
beyond (`default_maps`). Each cell holds ``trials`` episodes from the hanging pole, each
with its own start state (Sec. 5.3.1's ranges, `scenario.trials`) and noise draw.

The pieces are pure and separate: `grid_plants` (grid -> a `CartPoleParams` batch,
cell-major), `grid_trials` (the start states and the key), `evaluate` from
`jaxpole.evaluate` on that batch, and `success_grid` (per-episode success -> the
``(ny, nx)`` grid of counts). `robustness_map` chains them and returns plain Python
numbers for the report and ``results.json``.

Episode ``b`` of a map belongs to cell ``(i, j) = divmod(b // trials, nx)``: row ``i``
takes ``y_values[i]``, column ``j`` takes ``x_values[j]``. A pole length that varies
keeps the pole uniform (``J = m l^2 / 3``, `jaxpole.params.uniform_pole_inertia`),
as Table 3's plants do.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxpole.controller import Controller
from jaxpole.evaluate import DURATION, evaluate, wilson_interval
from jaxpole.experiments import scenario
from jaxpole.params import (
    FIELD_NAMES,
    CartPoleParams,
    table3_ranges,
    uniform_pole_inertia,
)
from jaxpole.plant import SAMPLE_PERIOD, Realism

# fields a map may vary (pole_inertia follows pole_mass and pole_com)
MAP_FIELDS = ("cart_mass", "pole_mass", "pole_com", "coulomb_friction",
              "viscous_friction")

# Table 3's range widened (the lower and upper ends of each default axis)
DEFAULT_SPANS = {
    "pole_com": (0.14, 0.30),
    "coulomb_friction": (1.0, 3.0),
    "cart_mass": (0.7, 1.4),
    "viscous_friction": (2.5, 6.0),
}


@dataclasses.dataclass(frozen=True)
class MapAxes:
    """The grid of one map: ``x`` and ``y`` name `CartPoleParams` fields (of
    `MAP_FIELDS`), ``x_values`` / ``y_values`` their values in SI units (ascending)."""

    x: str
    x_values: tuple[float, ...]
    y: str
    y_values: tuple[float, ...]

    def __post_init__(self):
        for axis in ("x", "y"):
            name, values = getattr(self, axis), getattr(self, f"{axis}_values")
            if name not in MAP_FIELDS:
                raise ValueError(
                    f"MapAxes.{axis} = {name!r} is not a field a map can vary; "
                    f"allowed: {list(MAP_FIELDS)}"
                )
            try:
                arr = np.asarray(values, dtype=float)
            except (TypeError, ValueError):
                arr = np.array([np.nan])
            if (arr.ndim != 1 or arr.size < 1 or not np.all(np.isfinite(arr))
                    or np.any(np.diff(arr) <= 0)):
                raise ValueError(
                    f"MapAxes.{axis}_values = {values!r} must be a non-empty, "
                    "strictly increasing sequence of finite numbers"
                )
            object.__setattr__(self, f"{axis}_values",
                               tuple(float(v) for v in arr))
        if self.x == self.y:
            raise ValueError(f"MapAxes: x and y are both {self.x!r}; they must differ")

    @property
    def name(self) -> str:
        """``"<x>-<y>"``, the map's key in the results."""
        return f"{self.x}-{self.y}"

    @property
    def shape(self) -> tuple[int, int]:
        """``(ny, nx)``: rows follow ``y``, columns ``x``."""
        return len(self.y_values), len(self.x_values)


def default_maps(nx: int = 7, ny: int = 7) -> tuple[MapAxes, ...]:
    """The study's two maps, ``nx x ny`` cells evenly spaced over `DEFAULT_SPANS`:
    pole length l x Coulomb friction F_c, and cart mass M x viscous friction k
    (Table 3: l 0.18-0.26 m, F_c 1.44-2.64 N, M 0.86-1.26 kg, k 3.26-5.26 N s/m)."""
    for name, value in (("nx", nx), ("ny", ny)):
        if not isinstance(value, int) or isinstance(value, bool) or value < 2:
            raise ValueError(f"default_maps: {name} = {value!r} must be an int >= 2")

    def axis(field, n):
        lo, hi = DEFAULT_SPANS[field]
        return tuple(float(v) for v in np.linspace(lo, hi, n))

    return (
        MapAxes("pole_com", axis("pole_com", nx), "coulomb_friction",
                axis("coulomb_friction", ny)),
        MapAxes("cart_mass", axis("cart_mass", nx), "viscous_friction",
                axis("viscous_friction", ny)),
    )


def table3_span(field: str) -> tuple[float, float]:
    """Table 3's randomisation range of ``field`` (for the maps' outline)."""
    lo, hi = table3_ranges().bounds[field]
    return float(lo), float(hi)


def _check_trials(trials) -> int:
    if not isinstance(trials, int) or isinstance(trials, bool) or trials < 1:
        raise ValueError(f"trials = {trials!r} must be an int >= 1 (episodes per cell)")
    return trials


def grid_plants(axes: MapAxes, trials: int, base: CartPoleParams | None = None
                ) -> CartPoleParams:
    """The plants of a map: ``base`` (default the nominal plant) with ``axes.x`` and
    ``axes.y`` set to each cell's values, each cell repeated ``trials`` times.

    Returns a `CartPoleParams` batch of ``ny * nx * trials`` plants, cell-major
    (episode ``b`` in cell ``divmod(b // trials, nx)``). The pole's inertia is the
    uniform pole's of each plant's m and l when a map varies either.
    """
    _check_trials(trials)
    base = CartPoleParams() if base is None else base
    if base.batch_shape != ():
        raise ValueError(f"grid_plants: base must be one plant, got batch shape "
                         f"{base.batch_shape}")
    ny, nx = axes.shape
    yy, xx = np.meshgrid(axes.y_values, axes.x_values, indexing="ij")
    per_episode = {
        axes.x: np.repeat(xx.ravel(), trials),
        axes.y: np.repeat(yy.ravel(), trials),
    }
    batch = ny * nx * trials
    values = {name: jnp.asarray(per_episode[name], float) if name in per_episode
              else jnp.broadcast_to(jnp.asarray(getattr(base, name), float), (batch,))
              for name in FIELD_NAMES}
    if {"pole_mass", "pole_com"} & set(per_episode):
        values["pole_inertia"] = uniform_pole_inertia(values["pole_mass"],
                                                      values["pole_com"])
    return CartPoleParams(**values)


def grid_trials(axes: MapAxes, trials: int, key: jax.Array,
                base: CartPoleParams | None = None) -> scenario.Trials:
    """`grid_plants` with `scenario.trials`' random start states and its run key."""
    plants = grid_plants(axes, trials, base)
    n = plants.batch_shape[0]
    return scenario.trials(CartPoleParams(), n, key).replace(params=plants)


def success_grid(success, axes: MapAxes, trials: int) -> np.ndarray:
    """Successes per cell: ``(ny, nx)`` int counts out of ``trials`` from the
    per-episode booleans ``success`` (shape ``(ny * nx * trials,)``, cell-major)."""
    _check_trials(trials)
    ny, nx = axes.shape
    s = np.asarray(success)
    if s.shape != (ny * nx * trials,):
        raise ValueError(f"success_grid: success has shape {s.shape}, expected "
                         f"({ny * nx * trials},) for a {ny} x {nx} grid of "
                         f"{trials} trials")
    return s.reshape(ny, nx, trials).sum(axis=-1).astype(int)


def robustness_map(
    controller: Controller,
    axes: MapAxes,
    key: jax.Array,
    *,
    trials: int,
    realism: Realism | None = None,
    base: CartPoleParams | None = None,
    batched_controller: bool = False,
    duration: float = DURATION,
    dt: float = SAMPLE_PERIOD,
    substeps: int = 1,
    shard: bool | None = None,
) -> dict:
    """Score ``controller`` on every cell of ``axes`` (`grid_trials` with ``key``;
    `jaxpole.evaluate` with ``realism``, ``dt`` and ``substeps``).

    ``batched_controller``: the controller's data carry the batch axis of
    `grid_plants` (one controller per episode). ``shard`` (default: when the batch
    divides over the local devices) spreads the batch over them.

    Returns plain Python numbers: ``x``, ``x_values``, ``y``, ``y_values``,
    ``trials``, ``successes`` (``ny x nx`` nested lists of counts), ``success_rate``
    (fractions), ``ci95_low`` / ``ci95_high`` (each cell's 95 % Wilson interval,
    `wilson_interval`), ``overall`` (successes, n, rate and interval over the map),
    and ``dt`` / ``substeps`` (the scoring step is ``dt / substeps``).
    """
    tr = grid_trials(axes, trials, key, base)
    n = tr.params.batch_shape[0]
    if shard is None:
        shard = n % jax.local_device_count() == 0
    metrics = evaluate(controller, tr.params, tr.key, states0=tr.states0,
                       duration=duration, dt=dt, realism=realism,
                       batched_controller=batched_controller, substeps=substeps,
                       shard=shard)
    counts = success_grid(metrics.success, axes, trials)
    ci = [[wilson_interval(int(c), trials) for c in row] for row in counts]
    total = int(counts.sum())
    lo, hi = wilson_interval(total, n)
    return {
        "x": axes.x,
        "x_values": list(axes.x_values),
        "y": axes.y,
        "y_values": list(axes.y_values),
        "trials": trials,
        "successes": counts.tolist(),
        "success_rate": (counts / trials).tolist(),
        "ci95_low": [[c[0] for c in row] for row in ci],
        "ci95_high": [[c[1] for c in row] for row in ci],
        "overall": {"successes": total, "n": n, "success_rate": total / n,
                    "success_ci95": [lo, hi]},
        "dt": float(dt),
        "substeps": int(substeps),
    }

