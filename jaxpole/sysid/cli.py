"""``jaxpole identify FILE...``: identification of recorded data, with diagnostics.

Each FILE is a jaxpole trajectory/pushes CSV or a complexpendulum CSV (see
`jaxpole.sysid.io`). Modes (``--mode auto`` picks one from the force):

* ``friction`` (every log a constant-force push): all pushes of all files go into
  one friction identification (Sec. 2.2); the headline names its route.
* ``inertial`` (a varying force, e.g. a closed-loop swing-up + balancing log): each
  file is identified by partial state-variable filtering (Sec. 2.3, route ``psvf``)
  and by the plain baseline (Savitzky-Golay derivatives + least squares,
  ``derivative_ls``), with the friction of ``--coulomb/--viscous`` subtracted. Only
  the informative part is used (the pole moving by at least ``--min-excitation``
  angle quanta within 0.5 s; the balancing part at the quantisation level is left
  out), inside ``--window START:END`` / ``--start``/``--end`` when given.
* ``free`` (no drive at all, PWM 0): what the pendulum equation alone identifies,
  ``L = (J+ml^2)/ml``, the pivot damping ``d/ml`` and, when the cart moved,
  ``ml/(M+m)`` (`jaxpole.sysid.free`).

``--validate`` simulates each identified model with jaxpole's simulator (RK4, exact
stick-slip friction) from the logged states under the logged force and reports the
multi-step prediction error at 0.2, 0.5 and 1 s (`jaxpole.sysid.validate`); in
inertial mode it also refines the least-squares result by the gradient fit through
the differentiable simulator (route ``gradient``), compares the routes on that error
and heads with the best; a predicted-vs-measured plot goes to ``--out DIR``.

Exit status 0 when the headline estimate of every file has status ok, 1 otherwise
(the failure and its reason are printed), 2 on misuse or unreadable input (one line
on stderr naming the option or file).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

import numpy as np


class UsageError(ValueError):
    """A bad option value (reported as one line, exit status 2)."""


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "identify",
        help="identify friction / inertial parameters from recorded CSV data",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    p.add_argument("files", nargs="+", metavar="FILE", help="CSV file(s)")
    p.add_argument("--mode", choices=("auto", "friction", "inertial", "free"),
                   default="auto")
    p.add_argument("--no-theta", action="store_true",
                   help="friction: ignore theta (the paper's routes only)")
    # numbers are parsed by `_check_options`, so every bad value gets one line
    p.add_argument("--pole-ratio", default=None,
                   help="friction: fix r = ml/(M+m) [m] in the pole correction")
    p.add_argument("--max-duration", default=None,
                   help="friction: use only the first SECONDS of each push")
    p.add_argument("--max-relative-rms", default="0.01",
                   help="friction: poor-fit threshold, RMS / travel (default 0.01)")
    p.add_argument("--lam", default="10",
                   help="inertial/free: filter constant lambda [1/s] (default 10)")
    p.add_argument("--gravity", default="9.81")
    p.add_argument("--coulomb", default="0",
                   help="inertial: Coulomb friction F_c [N] to subtract")
    p.add_argument("--viscous", default="0",
                   help="inertial: viscous friction k [N s/m] to subtract")
    p.add_argument("--recorded-velocities", action="store_true",
                   help="inertial: use the recorded velocities instead of central "
                        "differences of the positions")
    p.add_argument("--method", choices=("exact", "paper"), default="exact",
                   help="inertial: filter discretisation (default exact)")
    p.add_argument("--min-excitation", default="20",
                   help="inertial/free: leave out rows where the pole moves by fewer "
                        "angle quanta within 0.5 s (default 20; 0 keeps all)")
    p.add_argument("--max-relative-residual", default="0.1",
                   help="inertial/free: poor-fit threshold of each equation's "
                        "relative residual (default 0.1)")
    p.add_argument("--window", default=None, metavar="START:END",
                   help="inertial/free: use only START <= t <= END [s]")
    p.add_argument("--start", default=None, help="inertial/free: window start [s]")
    p.add_argument("--end", default=None, help="inertial/free: window end [s]")
    p.add_argument("--validate", action="store_true",
                   help="simulate the identified model(s) from the log, report the "
                        "prediction error per horizon, plot into --out")
    p.add_argument("--horizons", default="0.2,0.5,1",
                   help="validation horizons [s], comma separated (default 0.2,0.5,1)")
    p.add_argument("--gradient-iters", default="200",
                   help="inertial --validate: iterations of the gradient fit "
                        "(default 200; 0 skips it)")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="directory for the validation plot(s) and estimates.json")
    p.add_argument("--json", metavar="PATH", default=None,
                   help="also write the estimates to PATH as JSON")
    p.set_defaults(func=run)


# --------------------------------------------------------------------------------------
# Option checks (before any computation)
# --------------------------------------------------------------------------------------


def _number(args, name, *, low=None, strict=False, allow_none=False, unit=""):
    raw = getattr(args, name)
    opt = "--" + name.replace("_", "-")
    if raw is None:
        if allow_none:
            return None
        raise UsageError(f"{opt} is required")
    bound = "" if low is None else (f" {'>' if strict else '>='} {low:g}")
    allowed = f"a finite number{bound}" + (f" [{unit}]" if unit else "")
    try:
        value = float(raw)
    except (TypeError, ValueError):
        raise UsageError(f"{opt} {raw!r}: not a number; allowed: {allowed}") from None
    if not math.isfinite(value) or (low is not None and (
            value <= low if strict else value < low)):
        raise UsageError(f"{opt} {raw}: allowed: {allowed}")
    return value


def _writable_file(opt, path):
    if os.path.isdir(path):
        raise UsageError(f"{opt} {path}: is a directory; allowed: a file path")
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(parent):
        raise UsageError(f"{opt} {path}: directory {parent} does not exist")
    if os.path.exists(path) and not os.access(path, os.W_OK):
        raise UsageError(f"{opt} {path}: not writable")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{opt} {path}: directory {parent} is not writable")


def _writable_dir(opt, path):
    if os.path.exists(path) and not os.path.isdir(path):
        raise UsageError(f"{opt} {path}: exists and is not a directory; allowed: a "
                         "directory (created if missing)")
    target = path if os.path.isdir(path) else os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(target):
        raise UsageError(f"{opt} {path}: parent directory {target} does not exist")
    if not os.access(target, os.W_OK | os.X_OK):
        raise UsageError(f"{opt} {path}: {target} is not writable")


def _check_options(args) -> dict:
    """Every option parsed and range-checked; raises `UsageError` (one line)."""
    o = {}
    o["pole_ratio"] = _number(args, "pole_ratio", low=0.0, allow_none=True, unit="m")
    o["max_duration"] = _number(args, "max_duration", low=0.0, strict=True,
                                allow_none=True, unit="s")
    o["max_relative_rms"] = _number(args, "max_relative_rms", low=0.0, strict=True)
    o["lam"] = _number(args, "lam", low=0.0, strict=True, unit="1/s")
    o["gravity"] = _number(args, "gravity", low=0.0, strict=True, unit="m/s^2")
    o["coulomb"] = _number(args, "coulomb", low=0.0, unit="N")
    o["viscous"] = _number(args, "viscous", low=0.0, unit="N s/m")
    o["min_excitation"] = _number(args, "min_excitation", low=0.0)
    o["max_relative_residual"] = _number(args, "max_relative_residual", low=0.0,
                                         strict=True)
    iters = _number(args, "gradient_iters", low=0.0)
    if iters != int(iters) or iters > 100000:
        raise UsageError(f"--gradient-iters {args.gradient_iters}: allowed: an "
                         "integer 0..100000")
    o["gradient_iters"] = int(iters)
    try:
        hs = [float(v) for v in str(args.horizons).split(",")]
    except ValueError:
        hs = [math.nan]
    if not hs or not all(math.isfinite(h) and 0 < h <= 60 for h in hs):
        raise UsageError(f"--horizons {args.horizons}: allowed: comma-separated "
                         "seconds in (0, 60]")
    o["horizons"] = tuple(hs)
    start = _number(args, "start", allow_none=True, unit="s")
    end = _number(args, "end", allow_none=True, unit="s")
    if args.window is not None:
        if start is not None or end is not None:
            raise UsageError("--window cannot be combined with --start/--end")
        parts = str(args.window).split(":")
        try:
            if len(parts) != 2:
                raise ValueError
            start = float(parts[0]) if parts[0].strip() else None
            end = float(parts[1]) if parts[1].strip() else None
        except ValueError:
            raise UsageError(f"--window {args.window}: allowed: START:END in seconds "
                             "(either may be empty)") from None
        for v in (start, end):
            if v is not None and not math.isfinite(v):
                raise UsageError(f"--window {args.window}: allowed: finite seconds")
    if start is not None and end is not None and not start < end:
        raise UsageError(f"window start {start:g} s must be before its end {end:g} s")
    o["start"], o["end"] = start, end
    if args.json:
        _writable_file("--json", args.json)
    if args.out:
        _writable_dir("--out", args.out)
    if args.validate and not args.out:
        raise UsageError("--validate needs --out DIR for the plot")
    return o


# --------------------------------------------------------------------------------------
# Modes
# --------------------------------------------------------------------------------------


def _is_constant(force) -> bool:
    f = np.asarray(force, float)
    return bool(np.all(np.abs(f - f[0]) <= 1e-9 * max(1.0, abs(f[0]))))


def _kind(tr) -> str:
    if np.all(np.asarray(tr.force) == 0):
        return "free"
    return "friction" if _is_constant(tr.force) else "inertial"


def _friction(args, opts, trajs, out) -> int:
    from jaxpole.sysid.friction import identify_friction
    from jaxpole.sysid.status import status_message

    with_theta = not args.no_theta and all(t.theta is not None for t in trajs)
    pushes = [t.push(with_theta=with_theta) for t in trajs]
    res = identify_friction(pushes, pole_ratio=opts["pole_ratio"],
                            use_theta=with_theta, max_duration=opts["max_duration"],
                            max_relative_rms=opts["max_relative_rms"])
    print(f"friction identification (Sec. 2.2) from {len(pushes)} push(es)"
          + (", pole-corrected routes included" if res.corrected else ""))
    print(f"{'push':<40} {'F [N]':>7} {'n':>5} {'travel':>7}  "
          f"{'p1':>8} {'p2':>7} {'p3':>7} {'p4':>7} {'rms [mm]':>8}  status")
    tf, cf = res.transfer_function, res.curve_fit
    pushes_out = []
    for i, tr in enumerate(trajs):
        name = tr.source.split("/")[-1][-40:]
        code = int(res.push_status[i])
        print(f"{name:<40} {float(res.force[i]):7.3f} {int(res.n_samples[i]):5d} "
              f"{float(res.travel[i]):7.3f}  {float(tf.params[i, 0]):8.4f} "
              f"{float(tf.params[i, 1]):7.3f} {float(cf.params[i, 0]):7.4f} "
              f"{float(cf.params[i, 1]):7.3f} {1e3 * float(cf.rms[i]):8.3f}  "
              f"{status_message(code)}")
        pushes_out.append(dict(source=tr.source, force=float(res.force[i]),
                               status=code, p12=np.asarray(tf.params[i]).tolist(),
                               p34=np.asarray(cf.params[i]).tolist(),
                               rms=float(cf.rms[i])))
    print(f"\n{'route':<24} {'M+m [kg]':>9} {'F_c [N]':>8} {'k [Ns/m]':>9} "
          f"{'cond':>8}  status")
    routes = {}
    for name, r in res.routes().items():
        kp = np.asarray(r.kp)
        code = int(r.status)
        extra = ""
        if name.endswith("_com"):
            ok = np.asarray(r.push_status) == 0
            if ok.any():
                r_mean = np.mean(np.asarray(r.pole_ratio)[ok])
                extra = f"  (r = ml/(M+m) = {r_mean:.4f} m)"
        print(f"{name:<24} {kp[0]:9.4f} {kp[1]:8.4f} {kp[2]:9.4f} "
              f"{float(r.condition):8.2f}  {status_message(code)}{extra}")
        routes[name] = dict(kp=kp.tolist(), condition=float(r.condition), status=code)
    code = int(res.status)
    if code == 0:
        print(f"\nestimate: M+m = {float(res.total_mass):.4f} kg, "
              f"F_c = {float(res.coulomb):.4f} N, k = {float(res.viscous):.4f} N s/m "
              f"(route {res.headline}; ok)")
    else:
        print(f"\nFAILED: no friction estimate: {status_message(code)} "
              f"(route {res.headline})")
    out["friction"] = dict(total_mass=float(res.total_mass),
                           coulomb=float(res.coulomb), viscous=float(res.viscous),
                           status=code, route=res.headline, routes=routes,
                           pushes=pushes_out)
    return 0 if code == 0 else 1


def _window(tr, opts):
    if opts["start"] is None and opts["end"] is None:
        return tr
    return tr.window(opts["start"], opts["end"])


def _states(tr, differentiate=True):
    """``(N, 4)`` logged states: the angle unwrapped, velocities differentiated."""
    import jax.numpy as jnp

    from jaxpole.sysid.inertial import central_difference

    t = jnp.asarray(tr.t)
    x = jnp.asarray(tr.x)
    th = jnp.unwrap(jnp.asarray(tr.theta))
    if differentiate or tr.x_dot is None or tr.theta_dot is None:
        return jnp.stack([x, central_difference(t, x), th,
                          central_difference(t, th)], axis=1)
    return jnp.stack([x, jnp.asarray(tr.x_dot), th, jnp.asarray(tr.theta_dot)], 1)


def _segments(t, mask) -> str:
    """``"a-b s, c-d s"`` of the stretches where ``mask``."""
    m = np.asarray(mask, bool)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], m.astype(int), [0]])))
    parts = [f"{t[a]:.2f}-{t[b - 1]:.2f} s" for a, b in zip(edges[::2], edges[1::2],
                                                             strict=True)]
    if len(parts) > 6:
        parts = parts[:5] + [f"... ({len(parts)} stretches)"]
    return ", ".join(parts) if parts else "none"


def _print_validation(rows: dict, horizons):
    head = "".join(f"  {f'{h:g} s: x [mm] / th [rad]':>26}" for h in horizons)
    print(f"  {'model':<16}{head}")
    first = next(iter(rows.values()))
    for name, v in [("hold (no model)", None), *rows.items()]:
        src = first if v is None else v
        xs = np.asarray(src.hold_x_rms if v is None else src.x_rms)
        ts = np.asarray(src.hold_theta_rms if v is None else src.theta_rms)
        cells = "".join(f"  {1e3 * a:14.2f} / {b:9.4f}" for a, b in zip(xs, ts,
                                                                          strict=True))
        print(f"  {name:<16}{cells}")


def _score(v) -> float:
    """One number per model: mean over horizons of the errors relative to hold."""
    x = np.asarray(v.x_rms) / np.maximum(np.asarray(v.hold_x_rms), 1e-12)
    th = np.asarray(v.theta_rms) / np.maximum(np.asarray(v.hold_theta_rms), 1e-12)
    s = float(np.mean(x + th) / 2)
    return s if math.isfinite(s) else math.inf


def _plot_path(args, tr, suffix="validation"):
    base = os.path.splitext(os.path.basename(tr.source))[0] or "log"
    return os.path.join(args.out, f"{base}_{suffix}.png")


def _inertial(args, opts, trajs, out) -> int:
    import jax.numpy as jnp

    from jaxpole.sysid import status as st
    from jaxpole.sysid.inertial import identify_inertial, informative
    from jaxpole.sysid.status import status_message
    from jaxpole.sysid.validate import (
        derivative_ls,
        plant_for,
        plot_validation,
        validate,
    )

    rc = 0
    out["inertial"] = []
    fc, kv, g = opts["coulomb"], opts["viscous"], opts["gravity"]
    print("inertial identification (Sec. 2.3): partial state-variable filter "
          f"(psvf, lambda = {opts['lam']:g} 1/s, {args.method} discretisation) and "
          "Savitzky-Golay derivatives + least squares (derivative_ls); friction "
          f"F_c = {fc:g} N, k = {kv:g} N s/m subtracted")
    for tr0 in trajs:
        missing = [n for n in ("theta",) + (("x_dot", "theta_dot")
                                            if args.recorded_velocities else ())
                   if getattr(tr0, n) is None]
        if missing:
            raise ValueError(f"{tr0.source}: inertial identification needs columns "
                             f"{missing}")
        tr = _window(tr0, opts)
        t = np.asarray(tr.t, float)
        states = _states(tr, differentiate=not args.recorded_velocities)
        exc = opts["min_excitation"]
        used = (np.asarray(informative(t, jnp.asarray(states[:, 2]),
                                       min_excitation=exc)) if exc > 0
                else np.ones(t.shape, bool))
        print(f"\n{tr.source}: {t[-1] - t[0]:.2f} s at {1 / (t[1] - t[0]):.0f} Hz"
              + (f" (window {t[0]:.2f}-{t[-1]:.2f} s)" if tr is not tr0 else ""))
        print(f"  used {int(used.sum())} of {t.size} samples "
              f"({100 * used.mean():.1f} %): "
              + (f"where the pole moves >= {exc:g} angle quanta within 0.5 s: "
                 if exc > 0 else "all: ") + _segments(t, used))
        record = dict(source=tr.source, window=[float(t[0]), float(t[-1])],
                      used_samples=int(used.sum()), samples=int(t.size),
                      used=_segments(t, used), routes={})
        if used.sum() < 20:
            print(f"  FAILED: cannot identify: only {int(used.sum())} informative "
                  "samples (the pole hardly moves above the sensor resolution); "
                  "lower --min-excitation or choose a --window with motion")
            record["status"] = st.RANK_DEFICIENT
            out["inertial"].append(record)
            rc = 1
            continue
        res = identify_inertial(t, tr.x, np.asarray(states[:, 1]), tr.theta,
                                np.asarray(states[:, 3]), tr.force, g,
                                lam=opts["lam"], coulomb=fc, viscous=kv,
                                method=args.method,
                                differentiate=not args.recorded_velocities,
                                min_excitation=exc or None,
                                max_relative_residual=opts["max_relative_residual"])
        xi_ls, rel_ls = derivative_ls(jnp.asarray(t), jnp.asarray(tr.x),
                                      jnp.asarray(tr.theta),
                                      jnp.asarray(tr.force), coulomb=fc,
                                      viscous=kv, gravity=g,
                                      weight=jnp.asarray(used))
        rel_ls = np.asarray(rel_ls)
        xi_ls_np = np.asarray(xi_ls)
        ls_phys = (np.all(xi_ls_np > 0) and xi_ls_np[0] * xi_ls_np[2] > xi_ls_np[1]**2
                   and np.all(np.isfinite(xi_ls_np)))
        ls_code = (st.NONPHYSICAL if not ls_phys else st.POOR_FIT
                   if np.any(rel_ls > opts["max_relative_residual"]) else st.OK)
        routes = {
            "psvf": dict(xi=np.asarray(res.xi), friction=(fc, kv),
                         residual=np.asarray(res.equation_residual),
                         cond=float(res.condition), status=int(res.status)),
            "derivative_ls": dict(xi=xi_ls_np, friction=(fc, kv), residual=rel_ls,
                                  cond=math.nan, status=int(ls_code)),
        }
        validations = {}
        if args.validate:
            mask = used.copy()
            if opts["gradient_iters"] > 0 and routes["psvf"]["status"] == st.OK:
                routes["gradient"] = _gradient(tr, states, used, routes["psvf"],
                                               opts)
            for name, r in routes.items():
                x = np.asarray(r["xi"])
                if np.all(np.isfinite(x)) and np.all(x > 0) and x[0] * x[2] > x[1]**2:
                    plant = plant_for(jnp.asarray(r["xi"], states.dtype),
                                      *r["friction"], gravity=g)
                    validations[name] = validate(plant, t, states, tr.force,
                                                 horizons=opts["horizons"],
                                                 mask=mask)
        _print_routes(routes)
        ok = [n for n, r in routes.items() if r["status"] == st.OK]
        if validations:
            print("  validation: open-loop prediction from the logged state under "
                  "the logged force (jaxpole's simulator, RK4, stick-slip friction),"
                  f" RMS error at the horizon over "
                  f"{int(next(iter(validations.values())).n_starts)} starts in the "
                  "used part")
            _print_validation(validations, opts["horizons"])
            eligible = [n for n in validations if routes[n]["status"] == st.OK]
            head = (min(eligible, key=lambda n: _score(validations[n])) if eligible
                    else "psvf")
            path = _plot_path(args, tr)
            plot_validation(path, t, states, tr.force,
                            {n: plant_for(jnp.asarray(routes[n]["xi"], states.dtype),
                                          *routes[n]["friction"], gravity=g)
                             for n in validations},
                            title=f"{os.path.basename(tr.source)}: predicted (open "
                                  "loop, restarted every 1 s) vs measured")
            print(f"  plot: {path}")
            record["plot"] = path
        else:
            head = "psvf"
        h = routes[head]
        code = h["status"]
        if code == st.OK:
            xi = h["xi"]
            print(f"  estimate: xi = [M+m, ml, J+ml^2] = [{xi[0]:.5f}, {xi[1]:.5f}, "
                  f"{xi[2]:.6f}]" + (f", F_c = {h['friction'][0]:.4f} N, k = "
                                     f"{h['friction'][1]:.4f} N s/m"
                                     if head == "gradient" else "")
                  + f" (route {head}"
                  + ("; lowest validation error" if validations else "") + "; ok)")
        else:
            reason = status_message(code)
            if code == st.POOR_FIT:
                reason += (f" (relative residual cart {h['residual'][0]:.3f}, pole "
                           f"{h['residual'][1]:.3f} > "
                           f"{opts['max_relative_residual']:g})")
            others = [n for n in ok if n != head]
            print(f"  FAILED: no estimate from route {head}: {reason}"
                  + (f"; routes with status ok: {', '.join(others)}" if others
                     else ""))
        record.update(
            route=head, status=int(code), xi=np.asarray(h["xi"]).tolist(),
            routes={n: dict(xi=np.asarray(r["xi"]).tolist(),
                            friction=list(map(float, r["friction"])),
                            equation_residual=np.asarray(r["residual"]).tolist(),
                            condition=r["cond"], status=int(r["status"]))
                    for n, r in routes.items()},
            validation={n: v.as_dict() for n, v in validations.items()})
        out["inertial"].append(record)
        rc = max(rc, 0 if code == st.OK else 1)
    return rc


def _print_routes(routes):
    from jaxpole.sysid.status import status_message

    print(f"  {'route':<14} {'M+m [kg]':>9} {'ml [kg m]':>10} {'J+ml^2':>9} "
          f"{'F_c [N]':>8} {'k [Ns/m]':>8} {'res cart':>8} {'res pole':>8}  status")
    for name, r in routes.items():
        xi = np.asarray(r["xi"])
        res = np.asarray(r["residual"])
        print(f"  {name:<14} {xi[0]:9.5f} {xi[1]:10.5f} {xi[2]:9.6f} "
              f"{r['friction'][0]:8.4f} {r['friction'][1]:8.4f} {res[0]:8.4f} "
              f"{res[1]:8.4f}  {status_message(r['status'])}")


def _longest_stretches(used, count=4, min_len=60):
    """``[(a, b)]`` index ranges of the ``count`` longest stretches of ``used``
    longer than ``min_len`` samples."""
    m = np.asarray(used, bool)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], m.astype(int), [0]])))
    segs = sorted(((int(b - a), int(a), int(b)) for a, b in zip(edges[::2],
                                                               edges[1::2],
                                                               strict=True)),
                  reverse=True)
    return [(a, b) for n, a, b in segs[:count] if n > min_len]


def _gradient(tr, states, used, start, opts):
    """Route ``gradient``: `make_gradient_fit` from the psvf estimate on the (up to
    4 longest) stretches of used samples: xi and friction refined by the multi-step
    (0.2 s) prediction error through the simulator. Status ok when it ends finite
    and below its starting loss."""
    import jax.numpy as jnp

    from jaxpole.sysid import status as st
    from jaxpole.sysid.gradient import make_gradient_fit
    from jaxpole.sysid.validate import plant_for

    segs = _longest_stretches(used)
    dt = float(tr.t[1] - tr.t[0])
    fit = make_gradient_fit(dt=dt, horizon=20, stride=10,
                            n_iter=opts["gradient_iters"], learning_rate=0.005)
    fc, kv = start["friction"]
    dtype = states.dtype
    p0 = jnp.asarray([*start["xi"], max(fc, 1e-3), max(kv, 1e-3)], dtype)
    ref = plant_for(jnp.asarray(start["xi"], dtype), fc, kv, gravity=opts["gravity"])
    if not segs:
        return dict(xi=np.asarray(start["xi"]), friction=(fc, kv),
                    residual=np.array([math.nan, math.nan]), cond=math.nan,
                    status=int(st.NOT_AVAILABLE), loss=math.nan)
    data = tuple((states[None, a:b], jnp.asarray(tr.force[a:b], dtype)[None])
                 for a, b in segs)
    res = fit(p0, data, ref)
    est = np.asarray(res.estimate)
    improved = bool(res.finite) and float(res.loss) <= float(res.history[0])
    code = st.OK if improved else (st.NONFINITE if not bool(res.finite)
                                   else st.NOT_CONVERGED)
    return dict(xi=est[:3], friction=(float(est[3]), float(est[4])),
                residual=np.array([math.nan, math.nan]), cond=math.nan,
                status=int(code), loss=float(res.loss))


def _free(args, opts, trajs, out) -> int:
    import jax.numpy as jnp

    from jaxpole.sysid import status as st
    from jaxpole.sysid.free import free_swing_derivative_ls, identify_free_swing
    from jaxpole.sysid.inertial import informative
    from jaxpole.sysid.status import status_message
    from jaxpole.sysid.validate import plant_for, plot_validation, validate

    rc = 0
    out["free"] = []
    g = opts["gravity"]
    rel_max = opts["max_relative_residual"]
    print("free swing (no drive, F = 0): Eq. (4) has no scale, so only ratios are "
          "identifiable: from the pole equation L = (J+ml^2)/ml and the pivot damping "
          "c = d/ml; from the cart equation (cart moving) r = ml/(M+m), "
          "F_c/(M+m), k/(M+m). Not identifiable: M+m, ml, J+ml^2 themselves")
    for tr0 in trajs:
        if tr0.theta is None:
            raise ValueError(f"{tr0.source}: a free swing needs the theta column")
        driven = int(np.sum(np.asarray(tr0.force) != 0))
        if driven:
            raise ValueError(f"{tr0.source}: not a free swing: the force is non-zero "
                             f"at {driven} of {tr0.t.size} samples (the drive is on);"
                             " use --mode inertial or friction")
        tr = _window(tr0, opts)
        t = np.asarray(tr.t, float)
        exc = opts["min_excitation"]
        used = (np.asarray(informative(t, jnp.asarray(tr.theta), min_excitation=exc))
                if exc > 0 else np.ones(t.shape, bool))
        print(f"\n{tr.source}: {t[-1] - t[0]:.2f} s at {1 / (t[1] - t[0]):.0f} Hz, "
              f"used {int(used.sum())} of {t.size} samples: {_segments(t, used)}")
        res = identify_free_swing(t, tr.x, tr.theta, gravity=g, lam=opts["lam"],
                                  min_excitation=exc or None,
                                  max_relative_residual=rel_max)
        pole_code, cart_code = int(res.pole_status), int(res.cart_status)
        record = dict(source=tr.source, window=[float(t[0]), float(t[-1])],
                      used_samples=int(used.sum()), pole_status=pole_code,
                      cart_status=cart_code,
                      pole_residual=float(res.pole_residual),
                      cart_residual=float(res.cart_residual),
                      cart_travel=float(res.cart_travel))
        if pole_code == st.OK:
            L, c = float(res.length), float(res.damping)
            w = float(res.frequency)
            print(f"  pole equation (relative residual {float(res.pole_residual):.4f}"
                  f", cond {float(res.pole_condition):.3g}): ok")
            print(f"    L = (J+ml^2)/ml = {L:.4f} m  (small-swing natural frequency "
                  f"sqrt(g/L) = {w:.4f} rad/s, period {2 * math.pi / w:.4f} s)")
            print(f"    c = d/ml = {c:.5f} m/s  (pivot damping)")
            record.update(length=L, damping=c, frequency=w)
        else:
            print(f"  FAILED: pole equation: {status_message(pole_code)} (relative "
                  f"residual {float(res.pole_residual):.4f})")
        travel = float(res.cart_travel)
        if cart_code == st.NOT_AVAILABLE:
            print("  cart equation: not identifiable (the cart moved "
                  f"{1e3 * travel:.2f} mm: held)")
        elif cart_code == st.OK:
            fcm, fvm = (float(v) for v in np.asarray(res.cart_friction))
            print(f"  cart equation (relative residual {float(res.cart_residual):.4f}"
                  f", moved {1e3 * travel:.1f} mm): ok")
            print(f"    r = ml/(M+m) = {float(res.ratio):.5f} m, F_c/(M+m) = "
                  f"{fcm:.4f} m/s^2, k/(M+m) = {fvm:.4f} 1/s")
            record.update(ratio=float(res.ratio), cart_friction=[fcm, fvm])
        else:
            reason = status_message(cart_code)
            if cart_code == st.POOR_FIT:
                reason += (f" (relative residual {float(res.cart_residual):.3f} > "
                           f"{rel_max:g})")
            print(f"  FAILED: cart equation (moved {1e3 * travel:.1f} mm): {reason}; "
                  f"r = ml/(M+m) not identified (the rejected fit gave "
                  f"{float(res.ratio):.5f} m)")
        if args.validate and pole_code == st.OK:
            states = _states(tr)
            L = float(res.length)
            if cart_code == st.OK:
                r = float(res.ratio)
                fcm, fvm = (float(v) for v in np.asarray(res.cart_friction))
                model, label = (1.0, r, L * r), "free cart"
            else:
                # the cart as held: a Coulomb friction far above the pole's reaction
                # (|ml th_d^2| < 1 N per kg here) keeps it stuck from rest
                r = 0.05 * L
                fcm, fvm = 1e3, 0.0
                model, label = (1.0, r, L * r), "cart held (stuck by friction)"
                states = states.at[:, 1].set(0.0)
            # the baseline route (Savitzky-Golay + least squares), same cart model
            L_ls, c_ls, rel_ls = (float(v) for v in free_swing_derivative_ls(
                jnp.asarray(t), jnp.asarray(tr.x), jnp.asarray(tr.theta),
                gravity=g, weight=jnp.asarray(used)))
            print(f"  route derivative_ls (Savitzky-Golay + least squares): L = "
                  f"{L_ls:.4f} m, c = {c_ls:.5f} m/s, pole residual {rel_ls:.4f}")
            record["derivative_ls"] = dict(length=L_ls, damping=c_ls,
                                           pole_residual=rel_ls)
            plants = {}
            for name, length in (("psvf", L), ("derivative_ls", L_ls)):
                if length > 0:
                    xi_m = (model[0], model[1], length * model[1])
                    plants[name] = plant_for(jnp.asarray(xi_m, states.dtype), fcm,
                                             fvm, gravity=g)
            segs = _longest_stretches(used)
            if opts["gradient_iters"] > 0 and segs:
                # route gradient: the simulator's multi-step prediction error,
                # started from psvf; only L = (J+ml^2)/ml matters (no scale, F = 0)
                from jaxpole.sysid.gradient import make_gradient_fit

                fit = make_gradient_fit(dt=float(t[1] - t[0]), horizon=20, stride=50,
                                        n_iter=opts["gradient_iters"],
                                        learning_rate=0.005)
                dtype = states.dtype
                p0 = jnp.asarray([model[0], model[1], L * model[1], fcm,
                                  max(fvm, 1e-3)], dtype)
                data = tuple((states[None, a:b], jnp.zeros((1, b - a), dtype))
                             for a, b in segs)
                gres = fit(p0, data, plants["psvf"])
                est = np.asarray(gres.estimate)
                if bool(gres.finite) and float(gres.loss) <= float(gres.history[0]):
                    L_g = float(est[2] / est[1])
                    print(f"  route gradient (simulator, from psvf): L = {L_g:.4f} m")
                    record["gradient"] = dict(length=L_g, loss=float(gres.loss))
                    plants["gradient"] = plant_for(
                        jnp.asarray((model[0], model[1], L_g * model[1]), dtype),
                        fcm, fvm, gravity=g)
                else:
                    print("  route gradient: FAILED: did not improve on its start")
            vals = {n: validate(p, t, states, np.zeros_like(t),
                                horizons=opts["horizons"], mask=used)
                    for n, p in plants.items()}
            v = vals["psvf"]
            print(f"  validation ({label}; the simulator has no pivot damping, so c "
                  "is left out): open-loop prediction from the logged state, RMS "
                  f"error at the horizon over {int(v.n_starts)} starts")
            _print_validation(vals, opts["horizons"])
            path = _plot_path(args, tr)
            plot_validation(path, t, states, np.zeros_like(t), plants,
                            title=f"{os.path.basename(tr.source)}: free swing, "
                                  "predicted (open loop, restarted every 1 s) vs "
                                  "measured")
            print(f"  plot: {path}")
            record.update(validation=v.as_dict(),
                          validation_routes={n: x.as_dict() for n, x in vals.items()},
                          plot=path)
        out["free"].append(record)
        rc = max(rc, 0 if pole_code == st.OK else 1)
    return rc


def run(args) -> int:
    try:
        opts = _check_options(args)
    except UsageError as err:
        print(f"jaxpole identify: error: {err}", file=sys.stderr)
        return 2
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxpole.sysid.io import read_any

    try:
        trajs = [tr for path in args.files for tr in read_any(path)]
        mode = args.mode
        if mode == "auto":
            kinds = {_kind(t) for t in trajs}
            if len(kinds) > 1:
                raise ValueError(
                    "the files mix kinds of log (" + ", ".join(
                        f"{os.path.basename(t.source)}: {_kind(t)}" for t in trajs)
                    + "); identify them separately or pass --mode")
            mode = kinds.pop()
        if args.validate and mode == "friction":
            raise UsageError("--validate applies to inertial and free-swing logs, "
                             "not to friction pushes")
        if args.out:
            os.makedirs(args.out, exist_ok=True)
        out: dict = {"mode": mode}
        run_mode = {"friction": _friction, "inertial": _inertial, "free": _free}[mode]
        rc = run_mode(args, opts, trajs, out)
        text = json.dumps(out, indent=2, default=_json_default)
        if args.json:
            with open(args.json, "w") as fh:
                fh.write(text)
        if args.out:
            with open(os.path.join(args.out, "estimates.json"), "w") as fh:
                fh.write(text)
    except (ValueError, OSError) as err:
        print(f"jaxpole identify: error: {err}", file=sys.stderr)
        return 2
    return rc


def _json_default(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"not JSON serialisable: {type(v).__name__}")


def main(argv=None) -> int:  # pragma: no cover - convenience
    parser = argparse.ArgumentParser(prog="jaxpole")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)
