"""The ``jaxpole identify`` pipeline: logs in, frozen reports out (nothing printed
or written).

`identify_pushes` (constant-force pushes, Sec. 2.2) -> `FrictionReport`;
`identify_log` (a driven log, Sec. 2.3: routes psvf, derivative_ls and, validating,
gradient, all judged by `jaxpole.sysid.inertial.inertial_status`) ->
`InertialReport`; `identify_free` (no drive: ratios only) -> `FreeReport`;
`identify_logs`: the mode from the force (`choose_mode`), one report per log, as an
`IdentifyReport` (``as_dict()``: the JSON record). The headline is psvf, or with
validation the ok route of lowest prediction error (`score`). Figures are
`FigureData` (`render_figure`: PNG bytes), `output_stems` a distinct file stem per
log. Bad data raise ``ValueError`` naming the log (and line where known).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from jaxpole.sysid import status as st
from jaxpole.sysid.io import Trajectory

MODES = ("friction", "inertial", "free")
MIN_INFORMATIVE = 20  # fewest informative samples an inertial fit is tried on
NAN3 = (math.nan, math.nan, math.nan)


@dataclass(frozen=True)
class IdentifyOptions:
    """Settings of the pipeline (units as in `identify_inertial` /
    `identify_friction`); checked on construction (``ValueError`` naming the field).

    ``min_excitation`` 0 keeps every row; ``start``/``end`` [s] cut each log
    (None: its own ends); ``validate`` adds the prediction errors at ``horizons``
    [s] and, with ``gradient_iters > 0``, the gradient route.
    """

    lam: float = 10.0
    gravity: float = 9.81
    coulomb: float = 0.0
    viscous: float = 0.0
    method: str = "exact"
    recorded_velocities: bool = False
    min_excitation: float = 20.0
    max_relative_residual: float = 0.1
    max_relative_std: float = 0.05
    max_condition: float = 1e4
    start: float | None = None
    end: float | None = None
    validate: bool = False
    horizons: tuple[float, ...] = (0.2, 0.5, 1.0)
    gradient_iters: int = 200
    use_theta: bool = True
    pole_ratio: float | None = None
    max_duration: float | None = None
    max_relative_rms: float = 0.01

    def __post_init__(self):
        rules = dict(lam=(0.0, True), gravity=(0.0, True), coulomb=(0.0, False),
                     viscous=(0.0, False), min_excitation=(0.0, False),
                     max_relative_residual=(0.0, True),
                     max_relative_std=(0.0, True), max_condition=(1.0, False),
                     max_relative_rms=(0.0, True))
        for name, (low, strict) in rules.items():
            st.check_number(getattr(self, name), name, low=low, strict=strict)
        for name, low, strict in (("pole_ratio", 0.0, False),
                                  ("max_duration", 0.0, True),
                                  ("start", None, False), ("end", None, False)):
            if getattr(self, name) is not None:
                st.check_number(getattr(self, name), name, low=low, strict=strict)
        if self.start is not None and self.end is not None and not (
                self.start < self.end):
            raise ValueError(f"window start {self.start:g} s must be before its end "
                             f"{self.end:g} s")
        if self.method not in ("exact", "paper"):
            raise ValueError(f"method = {self.method!r}: allowed: 'exact', 'paper'")
        hs = tuple(self.horizons)
        if not hs or not all(math.isfinite(h) and 0 < h <= 60 for h in hs):
            raise ValueError(f"horizons = {self.horizons!r}: allowed: seconds in "
                             "(0, 60]")
        if (not isinstance(self.gradient_iters, int | np.integer)
                or not 0 <= self.gradient_iters <= 100000):
            raise ValueError(f"gradient_iters = {self.gradient_iters!r}: allowed: an "
                             "integer 0..100000")


@dataclass(frozen=True)
class RouteEstimate:
    """One route's ``xi = [M+m, ml, J+ml^2]`` [kg, kg m, kg m^2] with the friction
    ``(F_c [N], k [N s/m])`` it assumed (gradient: fitted), its int status, the
    relative residual per equation (cart, pole), the column-scaled condition
    number, the relative standard error per xi component (NaN where a route has
    none) and, for the gradient route, its final loss."""

    xi: tuple[float, float, float]
    friction: tuple[float, float]
    status: int
    equation_residual: tuple[float, float] = (math.nan, math.nan)
    condition: float = math.nan
    relative_std: tuple[float, float, float] = NAN3
    loss: float = math.nan

    @property
    def physical(self) -> bool:
        x = np.asarray(self.xi)
        return bool(np.all(np.isfinite(x)) and np.all(x > 0) and x[0] * x[2] > x[1]**2)

    def as_dict(self) -> dict:
        return dict(xi=list(self.xi), friction=list(self.friction),
                    equation_residual=list(self.equation_residual),
                    condition=self.condition, relative_std=list(self.relative_std),
                    status=self.status, status_message=st.status_message(self.status),
                    **({} if math.isnan(self.loss) else {"loss": self.loss}))


@dataclass(frozen=True, eq=False)
class FigureData:
    """What a predicted-vs-measured figure shows: ``t (N,)`` [s], logged
    ``states (N, 4)``, ``force (N,)`` [N] and the models by route name."""

    t: np.ndarray
    states: np.ndarray
    force: np.ndarray
    plants: Mapping
    title: str


@dataclass(frozen=True, eq=False)
class InertialReport:
    """`identify_log`'s answer for one log. ``headline`` is the route whose
    estimate counts, ``headline_reason`` why it was chosen, ``status`` its status
    and ``reason`` the explanation when that is not ok (empty when ok). ``routes``
    is empty when the log has too few informative samples."""

    source: str
    window: tuple[float, float]
    windowed: bool
    samples: int
    rate: float
    used_samples: int
    used_stretches: tuple[tuple[float, float], ...]
    min_excitation: float
    routes: Mapping[str, RouteEstimate]
    validation: Mapping
    headline: str
    headline_reason: str
    status: int
    reason: str
    figure: FigureData | None = None

    @property
    def estimate(self) -> RouteEstimate | None:
        """The headline route's estimate when its status is ok, else None."""
        return self.routes[self.headline] if self.status == st.OK else None

    def as_dict(self, plot: str | None = None) -> dict:
        h = self.routes.get(self.headline)
        return dict(
            source=self.source, window=list(self.window), samples=self.samples,
            used_samples=self.used_samples,
            used_stretches=[list(s) for s in self.used_stretches],
            route=self.headline, headline_reason=self.headline_reason,
            status=self.status, status_message=st.status_message(self.status),
            reason=self.reason, xi=None if h is None else list(h.xi),
            friction=None if h is None else list(h.friction),
            routes={n: r.as_dict() for n, r in self.routes.items()},
            validation={n: v.as_dict() for n, v in self.validation.items()},
            plot=plot)


@dataclass(frozen=True, eq=False)
class FreeReport:
    """`identify_free`'s answer for one free swing: ``result`` the filter route
    (`FreeSwingResult`), ``derivative_ls`` and ``gradient`` the other routes'
    ``L`` [m] (dicts, None when not computed; ``gradient_status`` says why),
    ``validation`` per route under ``validation_model`` (the cart free or held).
    ``status`` is the pole equation's (L, the headline); ``reason`` explains it."""

    source: str
    window: tuple[float, float]
    samples: int
    rate: float
    used_samples: int
    used_stretches: tuple[tuple[float, float], ...]
    result: object
    pole_status: int
    cart_status: int
    status: int
    reason: str
    cart_reason: str
    derivative_ls: Mapping | None = None
    gradient: Mapping | None = None
    gradient_status: int = st.NOT_AVAILABLE
    validation: Mapping = field(default_factory=dict)
    validation_model: str = ""
    figure: FigureData | None = None

    def as_dict(self, plot: str | None = None) -> dict:
        r = self.result
        out = dict(source=self.source, window=list(self.window), samples=self.samples,
                   used_samples=self.used_samples,
                   used_stretches=[list(s) for s in self.used_stretches],
                   status=self.status, pole_status=self.pole_status,
                   cart_status=self.cart_status, reason=self.reason,
                   cart_reason=self.cart_reason,
                   pole_residual=float(r.pole_residual),
                   pole_condition=float(r.pole_condition),
                   pole_relative_std=np.asarray(r.pole_relative_std).tolist(),
                   cart_residual=float(r.cart_residual),
                   cart_relative_std=np.asarray(r.cart_relative_std).tolist(),
                   cart_travel=float(r.cart_travel))
        if self.pole_status == st.OK:
            out.update(length=float(r.length), damping=float(r.damping),
                       frequency=float(r.frequency))
        if self.cart_status == st.OK:
            out.update(ratio=float(r.ratio),
                       cart_friction=np.asarray(r.cart_friction).tolist())
        if self.derivative_ls is not None:
            out["derivative_ls"] = dict(self.derivative_ls)
        if self.gradient is not None:
            out["gradient"] = dict(self.gradient)
        if self.validation:
            out.update(validation=self.validation["psvf"].as_dict(),
                       validation_model=self.validation_model,
                       validation_routes={n: v.as_dict()
                                          for n, v in self.validation.items()})
        out["plot"] = plot
        return out


@dataclass(frozen=True, eq=False)
class FrictionReport:
    """`identify_pushes`'s answer: ``result`` the `FrictionResult` of all pushes
    (one per entry of ``sources``), ``status`` and ``headline`` its primary
    estimate's."""

    sources: tuple[str, ...]
    result: object
    use_theta: bool
    status: int
    headline: str

    def as_dict(self) -> dict:
        res = self.result
        tf, cf = res.transfer_function, res.curve_fit
        pushes = [dict(source=s, force=float(res.force[i]),
                       status=int(res.push_status[i]),
                       p12=np.asarray(tf.params[i]).tolist(),
                       p34=np.asarray(cf.params[i]).tolist(), rms=float(cf.rms[i]))
                  for i, s in enumerate(self.sources)]
        routes = {n: dict(kp=np.asarray(r.kp).tolist(), condition=float(r.condition),
                          status=int(r.status))
                  for n, r in res.routes().items()}
        return dict(total_mass=float(res.total_mass), coulomb=float(res.coulomb),
                    viscous=float(res.viscous), status=self.status,
                    status_message=st.status_message(self.status),
                    route=self.headline, routes=routes, pushes=pushes)


@dataclass(frozen=True, eq=False)
class IdentifyReport:
    """Every log's report in one mode (``"friction"``: one `FrictionReport`;
    ``"inertial"``/``"free"``: one report per log in ``logs``)."""

    mode: str
    friction: FrictionReport | None = None
    logs: tuple = ()

    @property
    def ok(self) -> bool:
        """Whether every headline estimate has status ok."""
        if self.friction is not None:
            return self.friction.status == st.OK
        return all(r.status == st.OK for r in self.logs)

    def as_dict(self, plots: Sequence[str | None] | None = None) -> dict:
        """The JSON record; ``plots[i]``: the figure file of ``logs[i]``."""
        if self.friction is not None:
            return {"mode": self.mode, "friction": self.friction.as_dict()}
        plots = list(plots) if plots is not None else [None] * len(self.logs)
        return {"mode": self.mode,
                self.mode: [r.as_dict(p) for r, p in zip(self.logs, plots,
                                                         strict=True)]}


# --------------------------------------------------------------------------------------
# modes and checks
# --------------------------------------------------------------------------------------


def log_kind(tr: Trajectory) -> str:
    """``"free"`` (no force at all), ``"friction"`` (a constant force) or
    ``"inertial"`` (a varying force)."""
    f = np.asarray(tr.force, float)
    if f.size and np.all(f == 0):
        return "free"
    constant = f.size and np.all(np.abs(f - f[0]) <= 1e-9 * max(1.0, abs(f[0])))
    return "friction" if constant else "inertial"


def choose_mode(trajectories: Sequence[Trajectory], mode: str = "auto") -> str:
    """``mode``, or with ``"auto"`` the one kind of every log (`log_kind`);
    ``ValueError`` when the logs mix kinds or the mode is unknown."""
    if mode != "auto":
        if mode not in MODES:
            raise ValueError(f"mode = {mode!r}: allowed: 'auto', {', '.join(MODES)}")
        return mode
    kinds = {log_kind(t) for t in trajectories}
    if len(kinds) != 1:
        raise ValueError(
            "the files mix kinds of log (" + ", ".join(
                f"{os.path.basename(t.source)}: {log_kind(t)}" for t in trajectories)
            + "); identify them separately or pass --mode")
    return kinds.pop()


def _line(tr: Trajectory, i: int) -> str:
    lines = getattr(tr, "lines", None)
    return f" (line {int(lines[i])})" if lines is not None and i < len(lines) else ""


def check_log(tr: Trajectory, *, min_samples: int = 8, rtol: float = 1e-3) -> float:
    """The sample step [s] of a log; ``ValueError`` naming the log and the line
    unless its time is finite, strictly increasing, uniform (``rtol``) and at
    least ``min_samples`` long, and its signals finite."""
    t = np.asarray(tr.t, float)
    if t.size < min_samples:
        raise ValueError(f"{tr.source}: {t.size} sample(s); at least {min_samples} "
                         "are needed")
    for name in ("t", "x", "force", "theta", "x_dot", "theta_dot"):
        v = getattr(tr, name)
        if v is not None and not np.all(np.isfinite(v)):
            i = int(np.argmin(np.isfinite(v)))
            raise ValueError(f"{tr.source}: {name} is {float(v[i])!r} at sample {i}"
                             f"{_line(tr, i)}; allowed: finite numbers")
    d = np.diff(t)
    if np.any(d <= 0):
        i = int(np.argmax(d <= 0)) + 1
        raise ValueError(f"{tr.source}: time does not increase at sample {i}"
                         f"{_line(tr, i)}: {float(t[i])!r} after "
                         f"{float(t[i - 1])!r}")
    h = float(np.median(d))
    dev = np.abs(d - h) / h
    if np.any(dev > rtol):
        i = int(np.argmax(dev)) + 1
        raise ValueError(f"{tr.source}: time is not uniformly sampled: the step to "
                         f"sample {i}{_line(tr, i)} is {d[i - 1]:g} s, the median "
                         f"{h:g} s; resample the log first")
    return h


def _named(source: str, err: Exception) -> ValueError:
    text = str(err)
    return ValueError(text if text.startswith(source) else f"{source}: {text}")


def _window(tr: Trajectory, o: IdentifyOptions) -> Trajectory:
    if o.start is None and o.end is None:
        return tr
    return tr.window(o.start, o.end)


def _states(tr: Trajectory, differentiate: bool = True):
    """``(N, 4)`` logged states: the angle unwrapped, velocities differentiated
    (central differences) unless recorded ones are asked for."""
    import jax.numpy as jnp

    from jaxpole.sysid.inertial import central_difference

    t = jnp.asarray(tr.t)
    x = jnp.asarray(tr.x)
    th = jnp.unwrap(jnp.asarray(tr.theta))
    if differentiate or tr.x_dot is None or tr.theta_dot is None:
        return jnp.stack([x, central_difference(t, x), th,
                          central_difference(t, th)], axis=1)
    return jnp.stack([x, jnp.asarray(tr.x_dot), th, jnp.asarray(tr.theta_dot)], 1)


def _used(t, theta, min_excitation) -> np.ndarray:
    import jax.numpy as jnp

    from jaxpole.sysid.inertial import informative

    if not min_excitation:
        return np.ones(np.shape(t), bool)
    return np.asarray(informative(np.asarray(t, float), jnp.asarray(theta),
                                  min_excitation=min_excitation))


def stretches(t, mask) -> tuple[tuple[float, float], ...]:
    """``((t_start, t_end), ...)`` [s] of the runs of ``mask``."""
    m = np.asarray(mask, bool)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], m.astype(int), [0]])))
    return tuple((float(t[a]), float(t[b - 1])) for a, b in zip(edges[::2],
                                                               edges[1::2],
                                                               strict=True))


def longest_stretches(used, count: int = 4, min_len: int = 60):
    """``[(a, b)]`` index ranges of the ``count`` longest runs of ``used`` longer
    than ``min_len`` samples (the gradient route's data)."""
    m = np.asarray(used, bool)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], m.astype(int), [0]])))
    segs = sorted(((int(b - a), int(a), int(b)) for a, b in zip(edges[::2],
                                                               edges[1::2],
                                                               strict=True)),
                  reverse=True)
    return [(a, b) for n, a, b in segs[:count] if n > min_len]


def score(v) -> float:
    """One number per model's `Validation`: the mean over horizons of the x and
    theta errors relative to the hold predictor's (lower is better; inf if
    non-finite)."""
    x = np.asarray(v.x_rms) / np.maximum(np.asarray(v.hold_x_rms), 1e-12)
    th = np.asarray(v.theta_rms) / np.maximum(np.asarray(v.hold_theta_rms), 1e-12)
    s = float(np.mean(x + th) / 2)
    return s if math.isfinite(s) else math.inf


def route_reason(route: RouteEstimate, o: IdentifyOptions) -> str:
    """Why ``route``'s status is what it is, with the numbers behind it."""
    code = route.status
    text = st.status_message(code)
    if code == st.POOR_FIT:
        c, p = route.equation_residual
        text += (f" (relative residual cart {c:.3f}, pole {p:.3f} > "
                 f"{o.max_relative_residual:g})")
    elif code == st.UNCERTAIN:
        parts = ", ".join(f"{n} {100 * v:.1f} %" for n, v in
                          zip(("M+m", "ml", "J+ml^2"), route.relative_std,
                              strict=True))
        text += (f" (relative standard error {parts}; allowed <= "
                 f"{100 * o.max_relative_std:g} %)")
    elif code == st.ILL_CONDITIONED:
        text += f" (condition {route.condition:.3g} > {o.max_condition:g})"
    return text


# --------------------------------------------------------------------------------------
# friction (Sec. 2.2)
# --------------------------------------------------------------------------------------


def identify_pushes(trajectories: Sequence[Trajectory],
                    options: IdentifyOptions = IdentifyOptions()) -> FrictionReport:
    """All pushes in one friction identification (`identify_friction`); the
    pole correction is used when ``options.use_theta`` and every push has theta."""
    from jaxpole.sysid.friction import identify_friction

    trajectories = list(trajectories)
    if not trajectories:
        raise ValueError("no pushes to identify")
    for tr in trajectories:
        check_log(tr)
    with_theta = options.use_theta and all(t.theta is not None for t in trajectories)
    res = identify_friction([t.push(with_theta=with_theta) for t in trajectories],
                            pole_ratio=options.pole_ratio, use_theta=with_theta,
                            max_duration=options.max_duration,
                            max_relative_rms=options.max_relative_rms,
                            max_condition=options.max_condition)
    return FrictionReport(sources=tuple(t.source for t in trajectories), result=res,
                          use_theta=with_theta, status=int(res.status),
                          headline=res.headline)


# --------------------------------------------------------------------------------------
# inertial (Sec. 2.3)
# --------------------------------------------------------------------------------------


def _route(res, friction) -> RouteEstimate:
    def floats(v):
        return tuple(float(a) for a in np.asarray(v))

    return RouteEstimate(xi=floats(res.xi), friction=tuple(map(float, friction)),
                         status=int(res.status),
                         equation_residual=floats(res.equation_residual),
                         condition=float(res.condition),
                         relative_std=floats(res.relative_std))


def _gradient(tr, states, used, start: RouteEstimate, o: IdentifyOptions):
    """Route ``gradient``: `make_gradient_fit` from ``start`` on the (up to 4)
    longest stretches of used samples (0.2 s horizon); ok when it ends finite and
    below its starting loss."""
    import jax.numpy as jnp

    from jaxpole.sysid.gradient import make_gradient_fit
    from jaxpole.sysid.validate import plant_for

    fc, kv = start.friction
    segs = longest_stretches(used)
    if not segs:
        return RouteEstimate(xi=start.xi, friction=(fc, kv), status=st.NOT_AVAILABLE)
    dtype = states.dtype
    fit = make_gradient_fit(dt=float(tr.t[1] - tr.t[0]), horizon=20, stride=10,
                            n_iter=o.gradient_iters, learning_rate=0.005)
    p0 = jnp.asarray([*start.xi, max(fc, 1e-3), max(kv, 1e-3)], dtype)
    ref = plant_for(jnp.asarray(start.xi, dtype), fc, kv, gravity=o.gravity)
    data = tuple((states[None, a:b], jnp.asarray(tr.force[a:b], dtype)[None])
                 for a, b in segs)
    res = fit(p0, data, ref)
    est = np.asarray(res.estimate)
    finite = bool(res.finite)
    improved = finite and float(res.loss) <= float(res.history[0])
    code = st.OK if improved else (st.NOT_CONVERGED if finite else st.NONFINITE)
    return RouteEstimate(xi=tuple(float(v) for v in est[:3]),
                         friction=(float(est[3]), float(est[4])), status=int(code),
                         loss=float(res.loss))


def identify_log(tr: Trajectory,
                 options: IdentifyOptions = IdentifyOptions()) -> InertialReport:
    """Identify ``xi`` from one driven log (module docstring), with the friction
    ``options.coulomb``/``viscous`` subtracted; only the informative samples
    (``options.min_excitation``) inside the window are used."""
    try:
        return _identify_log(tr, options)
    except ValueError as err:
        raise _named(tr.source, err) from err


def _identify_log(tr0: Trajectory, o: IdentifyOptions) -> InertialReport:
    import jax.numpy as jnp

    from jaxpole.sysid.inertial import identify_inertial
    from jaxpole.sysid.validate import identify_derivative_ls, plant_for, validate

    missing = [n for n in ("theta",) + (("x_dot", "theta_dot")
                                        if o.recorded_velocities else ())
               if getattr(tr0, n) is None]
    if missing:
        raise ValueError(f"inertial identification needs the column(s) {missing}")
    tr = _window(tr0, o)
    check_log(tr)
    t = np.asarray(tr.t, float)
    states = _states(tr, differentiate=not o.recorded_velocities)
    used = _used(t, states[:, 2], o.min_excitation)
    base = dict(source=tr.source, window=(float(t[0]), float(t[-1])),
                windowed=tr is not tr0, samples=int(t.size),
                rate=float(1 / (t[1] - t[0])), used_samples=int(used.sum()),
                used_stretches=stretches(t, used), min_excitation=o.min_excitation)
    if used.sum() < MIN_INFORMATIVE:
        return InertialReport(
            **base, routes={}, validation={}, headline="psvf",
            headline_reason="no route computed", status=st.RANK_DEFICIENT,
            reason=(f"only {int(used.sum())} informative samples (the pole hardly "
                    "moves above the sensor resolution); lower the minimum "
                    "excitation or choose a window with motion"))
    fc, kv, g = o.coulomb, o.viscous, o.gravity
    checks = dict(max_condition=o.max_condition,
                  max_relative_residual=o.max_relative_residual,
                  max_relative_std=o.max_relative_std)
    psvf = identify_inertial(t, tr.x, np.asarray(states[:, 1]), tr.theta,
                             np.asarray(states[:, 3]), tr.force, g, lam=o.lam,
                             coulomb=fc, viscous=kv, method=o.method,
                             differentiate=not o.recorded_velocities,
                             min_excitation=o.min_excitation or None, **checks)
    dls = identify_derivative_ls(jnp.asarray(t), jnp.asarray(tr.x),
                                 jnp.asarray(tr.theta), jnp.asarray(tr.force),
                                 coulomb=fc, viscous=kv, gravity=g,
                                 weight=jnp.asarray(used), **checks)
    routes = {"psvf": _route(psvf, (fc, kv)), "derivative_ls": _route(dls, (fc, kv))}
    validations, figure = {}, None
    if o.validate:
        if o.gradient_iters > 0 and routes["psvf"].status == st.OK:
            routes["gradient"] = _gradient(tr, states, used, routes["psvf"], o)
        plants = {n: plant_for(jnp.asarray(r.xi, states.dtype), *r.friction,
                               gravity=g)
                  for n, r in routes.items() if r.physical}
        validations = {n: validate(p, t, states, tr.force, horizons=o.horizons,
                                   mask=used) for n, p in plants.items()}
        figure = FigureData(t=t, states=np.asarray(states),
                            force=np.asarray(tr.force, float), plants=plants,
                            title=f"{os.path.basename(tr.source)}: predicted (open "
                                  "loop, restarted every 1 s) vs measured")
    eligible = [n for n in validations if routes[n].status == st.OK]
    if not validations:
        head, why = "psvf", "the filter route (Sec. 2.3); no validation to compare by"
    elif eligible:
        head = min(eligible, key=lambda n: score(validations[n]))
        why = "lowest validation error of the routes with status ok"
    else:
        head, why = "psvf", "no route has status ok: the filter route is reported"
    h = routes[head]
    reason = "" if h.status == st.OK else route_reason(h, o)
    return InertialReport(**base, routes=routes, validation=validations,
                          headline=head, headline_reason=why, status=h.status,
                          reason=reason, figure=figure)


# --------------------------------------------------------------------------------------
# free swing
# --------------------------------------------------------------------------------------


def identify_free(tr: Trajectory,
                  options: IdentifyOptions = IdentifyOptions()) -> FreeReport:
    """Identify a free swing (no drive): ``L = (J+ml^2)/ml``, ``d/ml`` and, when
    the cart moved, ``ml/(M+m)`` (`identify_free_swing`); with validation also the
    derivative_ls and gradient routes' ``L`` and their prediction errors."""
    try:
        return _identify_free(tr, options)
    except ValueError as err:
        raise _named(tr.source, err) from err


def _identify_free(tr0: Trajectory, o: IdentifyOptions) -> FreeReport:
    import jax.numpy as jnp

    from jaxpole.sysid.free import free_swing_derivative_ls, identify_free_swing
    from jaxpole.sysid.validate import plant_for, validate

    if tr0.theta is None:
        raise ValueError("a free swing needs the theta column")
    driven = int(np.sum(np.asarray(tr0.force) != 0))
    if driven:
        raise ValueError(f"not a free swing: the force is non-zero at {driven} of "
                         f"{tr0.t.size} samples (the drive is on); use the inertial "
                         "or friction mode")
    tr = _window(tr0, o)
    check_log(tr)
    t = np.asarray(tr.t, float)
    g = o.gravity
    used = _used(t, tr.theta, o.min_excitation)
    res = identify_free_swing(t, tr.x, tr.theta, gravity=g, lam=o.lam,
                              min_excitation=o.min_excitation or None,
                              max_relative_residual=o.max_relative_residual,
                              max_condition=o.max_condition,
                              max_relative_std=o.max_relative_std)
    pole, cart = int(res.pole_status), int(res.cart_status)
    reason = "" if pole == st.OK else st.status_message(pole)
    if pole == st.POOR_FIT:
        reason += (f" (relative residual {float(res.pole_residual):.4f} > "
                   f"{o.max_relative_residual:g})")
    elif pole == st.UNCERTAIN:
        reason += (f" (relative standard error of L "
                   f"{100 * float(res.pole_relative_std[0]):.1f} %)")
    cart_reason = "" if cart in (st.OK, st.NOT_AVAILABLE) else st.status_message(cart)
    if cart == st.POOR_FIT:
        cart_reason += (f" (relative residual {float(res.cart_residual):.3f} > "
                        f"{o.max_relative_residual:g})")
    base = dict(source=tr.source, window=(float(t[0]), float(t[-1])),
                samples=int(t.size), rate=float(1 / (t[1] - t[0])),
                used_samples=int(used.sum()), used_stretches=stretches(t, used),
                result=res, pole_status=pole, cart_status=cart, status=pole,
                reason=reason, cart_reason=cart_reason)
    if not (o.validate and pole == st.OK):
        return FreeReport(**base)
    states = _states(tr)
    L = float(res.length)
    if cart == st.OK:
        r = float(res.ratio)
        fcm, fvm = (float(v) for v in np.asarray(res.cart_friction))
        label = "free cart"
    else:
        # the cart as held: a Coulomb friction far above the pole's reaction
        # (|ml th_d^2| < 1 N per kg here) keeps it stuck from rest
        r, fcm, fvm = 0.05 * L, 1e3, 0.0
        label = "cart held (stuck by friction)"
        states = states.at[:, 1].set(0.0)
    L_ls, c_ls, rel_ls = (float(v) for v in free_swing_derivative_ls(
        jnp.asarray(t), jnp.asarray(tr.x), jnp.asarray(tr.theta), gravity=g,
        weight=jnp.asarray(used)))
    dtype = states.dtype

    def model(length):
        return plant_for(jnp.asarray((1.0, r, length * r), dtype), fcm, fvm,
                         gravity=g)

    plants = {n: model(length) for n, length in (("psvf", L), ("derivative_ls", L_ls))
              if length > 0}
    gradient, g_status = None, st.NOT_AVAILABLE
    segs = longest_stretches(used)
    if o.gradient_iters > 0 and segs:
        # the simulator's multi-step prediction error, started from psvf; only
        # L = (J+ml^2)/ml matters (no scale, F = 0)
        from jaxpole.sysid.gradient import make_gradient_fit

        fit = make_gradient_fit(dt=float(t[1] - t[0]), horizon=20, stride=50,
                                n_iter=o.gradient_iters, learning_rate=0.005)
        p0 = jnp.asarray([1.0, r, L * r, fcm, max(fvm, 1e-3)], dtype)
        data = tuple((states[None, a:b], jnp.zeros((1, b - a), dtype))
                     for a, b in segs)
        gres = fit(p0, data, plants["psvf"])
        est = np.asarray(gres.estimate)
        finite = bool(gres.finite)
        if finite and float(gres.loss) <= float(gres.history[0]):
            L_g = float(est[2] / est[1])
            gradient, g_status = dict(length=L_g, loss=float(gres.loss)), st.OK
            plants["gradient"] = model(L_g)
        else:
            g_status = st.NOT_CONVERGED if finite else st.NONFINITE
    vals = {n: validate(p, t, states, np.zeros_like(t), horizons=o.horizons,
                        mask=used) for n, p in plants.items()}
    figure = FigureData(t=t, states=np.asarray(states), force=np.zeros_like(t),
                        plants=plants,
                        title=f"{os.path.basename(tr.source)}: free swing, predicted "
                              "(open loop, restarted every 1 s) vs measured")
    return FreeReport(**base, derivative_ls=dict(length=L_ls, damping=c_ls,
                                                 pole_residual=rel_ls),
                      gradient=gradient, gradient_status=g_status, validation=vals,
                      validation_model=label, figure=figure)


# --------------------------------------------------------------------------------------
# all logs
# --------------------------------------------------------------------------------------


def identify_logs(trajectories: Sequence[Trajectory],
                  options: IdentifyOptions = IdentifyOptions(),
                  mode: str = "auto") -> IdentifyReport:
    """Every log in one mode (`choose_mode`): friction pushes together, inertial
    and free-swing logs one by one. ``ValueError`` for validation of pushes."""
    trajectories = list(trajectories)
    if not trajectories:
        raise ValueError("no logs to identify")
    mode = choose_mode(trajectories, mode)
    if mode == "friction":
        if options.validate:
            raise ValueError("validation applies to inertial and free-swing logs, "
                             "not to friction pushes")
        return IdentifyReport(mode, friction=identify_pushes(trajectories, options))
    one = identify_log if mode == "inertial" else identify_free
    return IdentifyReport(mode, logs=tuple(one(t, options) for t in trajectories))


def render_figure(figure: FigureData) -> bytes:
    """The predicted-vs-measured figure as PNG bytes
    (`jaxpole.sysid.validate.validation_png`)."""
    from jaxpole.sysid.validate import validation_png

    return validation_png(figure.t, figure.states, figure.force, dict(figure.plants),
                          title=figure.title)


def output_stems(sources: Sequence[str]) -> list[str]:
    """A distinct file stem per log source, deterministic: the file's name without
    extension (``_pushN`` added for a push of a pushes file); names shared by
    several sources get their parent folder's name in front, and any still shared
    their 1-based position after."""
    split = []
    for src in sources:
        path, _, push = str(src).partition("#push=")
        stem = os.path.splitext(os.path.basename(path))[0] or "log"
        split.append((path, stem + (f"_push{push}" if push else "")))
    stems = [s for _, s in split]
    counts = {s: stems.count(s) for s in stems}
    stems = [(f"{os.path.basename(os.path.dirname(os.path.abspath(p))) or 'root'}_{s}"
              if counts[s] > 1 else s) for p, s in split]
    counts = {s: stems.count(s) for s in stems}
    stems = [f"{s}_{i + 1}" if counts[s] > 1 else s for i, s in enumerate(stems)]
    out: list[str] = []
    for s in stems:  # e.g. a source named "a_1" beside two named "a"
        while s in out:
            s += "_"
        out.append(s)
    return out
