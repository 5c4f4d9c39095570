"""``jaxpole identify FILE...``: identification of recorded data, with diagnostics.

Each FILE is a jaxpole trajectory/pushes CSV or a complexpendulum CSV (see
`jaxpole.sysid.io`). Modes (``--mode auto`` picks one from the force): ``friction``
(every log a constant-force push: all pushes in one identification, Sec. 2.2),
``inertial`` (a varying force: each log by the filter route psvf and the
derivative_ls baseline, Sec. 2.3, the ``--coulomb/--viscous`` friction
subtracted, only the informative part inside ``--window`` used) and ``free`` (no
drive: ``L = (J+ml^2)/ml``, ``d/ml`` and, when the cart moved, ``ml/(M+m)``).
``--validate`` simulates each model from the logged states and reports the
multi-step prediction error (adding the gradient route in inertial mode and
heading with the best) and writes ``STEM_validation.png`` per log into ``--out``.

This module parses, calls `jaxpole.sysid.pipeline`, prints and writes atomically
(no output may be an input). Exit status 0 when every headline is ok, 1 otherwise,
2 on misuse or bad input (one line by `jaxpole.cli`; ``--debug``: traceback).
"""

from __future__ import annotations

import math
import os

import numpy as np

from jaxpole.cli import UsageError, check_output_dir, check_output_file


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
    p.add_argument("--max-relative-std", default="0.05",
                   help="inertial/free: UNCERTAIN above this relative standard "
                        "error of a parameter (default 0.05)")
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
# option checks (before any work)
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


def _window(args, start, end):
    if args.window is None:
        return start, end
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
    return start, end


def _check_options(args):
    """Every option parsed and range-checked into `IdentifyOptions`; raises
    `UsageError` (one line naming the option)."""
    from jaxpole.sysid.pipeline import IdentifyOptions

    n = {}
    n["pole_ratio"] = _number(args, "pole_ratio", low=0.0, allow_none=True, unit="m")
    n["max_duration"] = _number(args, "max_duration", low=0.0, strict=True,
                                allow_none=True, unit="s")
    n["max_relative_rms"] = _number(args, "max_relative_rms", low=0.0, strict=True)
    n["lam"] = _number(args, "lam", low=0.0, strict=True, unit="1/s")
    n["gravity"] = _number(args, "gravity", low=0.0, strict=True, unit="m/s^2")
    n["coulomb"] = _number(args, "coulomb", low=0.0, unit="N")
    n["viscous"] = _number(args, "viscous", low=0.0, unit="N s/m")
    n["min_excitation"] = _number(args, "min_excitation", low=0.0)
    n["max_relative_residual"] = _number(args, "max_relative_residual", low=0.0,
                                         strict=True)
    n["max_relative_std"] = _number(args, "max_relative_std", low=0.0, strict=True)
    iters = _number(args, "gradient_iters", low=0.0)
    if iters != int(iters) or iters > 100000:
        raise UsageError(f"--gradient-iters {args.gradient_iters}: allowed: an "
                         "integer 0..100000")
    try:
        hs = [float(v) for v in str(args.horizons).split(",")]
    except ValueError:
        hs = [math.nan]
    if not hs or not all(math.isfinite(h) and 0 < h <= 60 for h in hs):
        raise UsageError(f"--horizons {args.horizons}: allowed: comma-separated "
                         "seconds in (0, 60]")
    start, end = _window(args, _number(args, "start", allow_none=True, unit="s"),
                         _number(args, "end", allow_none=True, unit="s"))
    if start is not None and end is not None and not start < end:
        raise UsageError(f"window start {start:g} s must be before its end {end:g} s")
    if args.validate and not args.out:
        raise UsageError("--validate needs --out DIR for the plot")
    return IdentifyOptions(method=args.method,
                           recorded_velocities=args.recorded_velocities,
                           start=start, end=end, validate=args.validate,
                           horizons=tuple(hs), gradient_iters=int(iters),
                           use_theta=not args.no_theta, **n)


def _inputs(files) -> list[str]:
    """The files a run reads: the logs and any ``params.xml`` beside them."""
    out = list(files)
    for f in files:
        xml = os.path.join(os.path.dirname(f), "params.xml")
        if os.path.exists(xml):
            out.append(xml)
    return out


def _check_outputs(args, inputs) -> None:
    from jaxpole.files import check_not_input

    if args.json:
        check_output_file("--json", args.json)
        check_not_input(args.json, inputs, "--json")
    if args.out:
        check_output_dir("--out", args.out)
        check_not_input(os.path.join(args.out, "estimates.json"), inputs, "--out")


def _plot_paths(args, sources, inputs) -> list[str | None]:
    """``--out/STEM_validation.png`` per log source (`output_stems`: distinct),
    each checked to be no input and not ``--json``; None without --validate."""
    from jaxpole.files import check_not_input, same_file
    from jaxpole.sysid.pipeline import output_stems

    if not (args.validate and args.out):
        return [None] * len(sources)
    paths = []
    for source, stem in zip(sources, output_stems(sources), strict=True):
        path = os.path.join(args.out, f"{stem}_validation.png")
        check_not_input(path, inputs, "--out")
        if args.json and same_file(path, args.json):
            raise UsageError(f"--json {args.json!r} is the plot of {source}; "
                             "allowed: another path")
        paths.append(path)
    return paths


# --------------------------------------------------------------------------------------
# run
# --------------------------------------------------------------------------------------


def run(args) -> int:
    """Parse, check, identify, print, write; errors propagate to `jaxpole.cli`."""
    options = _check_options(args)
    inputs = _inputs(args.files)
    _check_outputs(args, inputs)
    import jax

    from jaxpole.files import atomic_write_bytes, write_json
    from jaxpole.sysid import pipeline
    from jaxpole.sysid.io import read_any

    with jax.enable_x64(True):
        trajs = [tr for path in args.files for tr in read_any(path)]
        mode = pipeline.choose_mode(trajs, args.mode)
        if args.validate and mode == "friction":
            raise UsageError("--validate applies to inertial and free-swing logs, "
                             "not to friction pushes")
        paths = _plot_paths(args, [t.source for t in trajs], inputs)
        report = pipeline.identify_logs(trajs, options, mode)
        plots = None
        if mode == "friction":
            print_friction(report.friction)
        else:
            plots = [p if r.figure is not None else None
                     for r, p in zip(report.logs, paths, strict=True)]
            printer = print_inertial if mode == "inertial" else print_free
            printer(report.logs, options, plots)
        for r, path in zip(report.logs, plots or [], strict=True):
            if path is not None:
                _write(path, atomic_write_bytes, pipeline.render_figure(r.figure))
        record = report.as_dict(plots)
        if args.json:
            _write(args.json, write_json, record)
        if args.out:
            _write(os.path.join(args.out, "estimates.json"), write_json, record)
    return 0 if report.ok else 1


def _write(path, writer, data) -> None:
    """``writer(path, data)``; an ``OSError`` that names no file (a full disk)
    is raised again naming ``path``."""
    try:
        writer(path, data)
    except OSError as err:
        if err.filename is not None:
            raise
        raise OSError(err.errno, err.strerror or str(err), path) from err


# --------------------------------------------------------------------------------------
# printing
# --------------------------------------------------------------------------------------


def _segments(stretches) -> str:
    parts = [f"{a:.2f}-{b:.2f} s" for a, b in stretches]
    if len(parts) > 6:
        parts = parts[:5] + [f"... ({len(parts)} stretches)"]
    return ", ".join(parts) if parts else "none"


def print_friction(rep) -> None:
    from jaxpole.sysid.status import status_message

    res = rep.result
    print(f"friction identification (Sec. 2.2) from {len(rep.sources)} push(es)"
          + (", pole-corrected routes included" if res.corrected else ""))
    print(f"{'push':<40} {'F [N]':>7} {'n':>5} {'travel':>7}  "
          f"{'p1':>8} {'p2':>7} {'p3':>7} {'p4':>7} {'rms [mm]':>8}  status")
    tf, cf = res.transfer_function, res.curve_fit
    for i, source in enumerate(rep.sources):
        name = source.split("/")[-1][-40:]
        print(f"{name:<40} {float(res.force[i]):7.3f} {int(res.n_samples[i]):5d} "
              f"{float(res.travel[i]):7.3f}  {float(tf.params[i, 0]):8.4f} "
              f"{float(tf.params[i, 1]):7.3f} {float(cf.params[i, 0]):7.4f} "
              f"{float(cf.params[i, 1]):7.3f} {1e3 * float(cf.rms[i]):8.3f}  "
              f"{status_message(res.push_status[i])}")
    print(f"\n{'route':<24} {'M+m [kg]':>9} {'F_c [N]':>8} {'k [Ns/m]':>9} "
          f"{'cond':>8}  status")
    for name, r in res.routes().items():
        kp = np.asarray(r.kp)
        extra = ""
        if name.endswith("_com"):
            ok = np.asarray(r.push_status) == 0
            if ok.any():
                extra = (f"  (r = ml/(M+m) = "
                         f"{np.mean(np.asarray(r.pole_ratio)[ok]):.4f} m)")
        print(f"{name:<24} {kp[0]:9.4f} {kp[1]:8.4f} {kp[2]:9.4f} "
              f"{float(r.condition):8.2f}  {status_message(r.status)}{extra}")
    if rep.status == 0:
        print(f"\nestimate: M+m = {float(res.total_mass):.4f} kg, "
              f"F_c = {float(res.coulomb):.4f} N, k = {float(res.viscous):.4f} N s/m "
              f"(route {rep.headline}; ok)")
    else:
        print(f"\nFAILED: no friction estimate: {status_message(rep.status)} "
              f"(route {rep.headline})")


def _print_validation(rows: dict, horizons) -> None:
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


def print_inertial(reports, o, plots) -> None:
    from jaxpole.sysid import status as st

    print("inertial identification (Sec. 2.3): partial state-variable filter "
          f"(psvf, lambda = {o.lam:g} 1/s, {o.method} discretisation) and "
          "Savitzky-Golay derivatives + least squares (derivative_ls); friction "
          f"F_c = {o.coulomb:g} N, k = {o.viscous:g} N s/m subtracted")
    for r, plot in zip(reports, plots, strict=True):
        t0, t1 = r.window
        print(f"\n{r.source}: {t1 - t0:.2f} s at {r.rate:.0f} Hz"
              + (f" (window {t0:.2f}-{t1:.2f} s)" if r.windowed else ""))
        exc = r.min_excitation
        print(f"  used {r.used_samples} of {r.samples} samples "
              f"({100 * r.used_samples / r.samples:.1f} %): "
              + (f"where the pole moves >= {exc:g} angle quanta within 0.5 s: "
                 if exc > 0 else "all: ") + _segments(r.used_stretches))
        if not r.routes:
            print(f"  FAILED: cannot identify: {r.reason}")
            continue
        print(f"  {'route':<14} {'M+m [kg]':>9} {'ml [kg m]':>10} {'J+ml^2':>9} "
              f"{'F_c [N]':>8} {'k [Ns/m]':>8} {'res cart':>8} {'res pole':>8} "
              f"{'sd [%]':>7}  status")
        for name, e in r.routes.items():
            sd = 100 * max(e.relative_std)
            print(f"  {name:<14} {e.xi[0]:9.5f} {e.xi[1]:10.5f} {e.xi[2]:9.6f} "
                  f"{e.friction[0]:8.4f} {e.friction[1]:8.4f} "
                  f"{e.equation_residual[0]:8.4f} {e.equation_residual[1]:8.4f} "
                  f"{sd:7.2f}  {st.status_message(e.status)}")
        if r.validation:
            n = int(next(iter(r.validation.values())).n_starts)
            print("  validation: open-loop prediction from the logged state under "
                  "the logged force (jaxpole's simulator, RK4, stick-slip friction),"
                  f" RMS error at the horizon over {n} starts in the used part")
            _print_validation(r.validation, o.horizons)
        if plot:
            print(f"  plot: {plot}")
        h = r.routes[r.headline]
        if r.status == st.OK:
            xi = h.xi
            print(f"  estimate: xi = [M+m, ml, J+ml^2] = [{xi[0]:.5f}, {xi[1]:.5f}, "
                  f"{xi[2]:.6f}]" + (f", F_c = {h.friction[0]:.4f} N, k = "
                                     f"{h.friction[1]:.4f} N s/m"
                                     if r.headline == "gradient" else "")
                  + f" (route {r.headline}"
                  + ("; lowest validation error" if r.validation else "") + "; ok)")
        else:
            others = [n for n, e in r.routes.items()
                      if e.status == st.OK and n != r.headline]
            print(f"  FAILED: no estimate from route {r.headline}: {r.reason}"
                  + (f"; routes with status ok: {', '.join(others)}" if others
                     else ""))


def print_free(reports, o, plots) -> None:
    from jaxpole.sysid import status as st

    print("free swing (no drive, F = 0): Eq. (4) has no scale, so only ratios are "
          "identifiable: from the pole equation L = (J+ml^2)/ml and the pivot damping "
          "c = d/ml; from the cart equation (cart moving) r = ml/(M+m), "
          "F_c/(M+m), k/(M+m). Not identifiable: M+m, ml, J+ml^2 themselves")
    for rep, plot in zip(reports, plots, strict=True):
        res = rep.result
        t0, t1 = rep.window
        print(f"\n{rep.source}: {t1 - t0:.2f} s at {rep.rate:.0f} Hz, "
              f"used {rep.used_samples} of {rep.samples} samples: "
              f"{_segments(rep.used_stretches)}")
        if rep.pole_status == st.OK:
            L, c, w = float(res.length), float(res.damping), float(res.frequency)
            print(f"  pole equation (relative residual {float(res.pole_residual):.4f}"
                  f", cond {float(res.pole_condition):.3g}): ok")
            print(f"    L = (J+ml^2)/ml = {L:.4f} m  (small-swing natural frequency "
                  f"sqrt(g/L) = {w:.4f} rad/s, period {2 * math.pi / w:.4f} s)")
            print(f"    c = d/ml = {c:.5f} m/s  (pivot damping)")
        else:
            print(f"  FAILED: pole equation: {rep.reason}")
        travel = float(res.cart_travel)
        if rep.cart_status == st.NOT_AVAILABLE:
            print("  cart equation: not identifiable (the cart moved "
                  f"{1e3 * travel:.2f} mm: held)")
        elif rep.cart_status == st.OK:
            fcm, fvm = (float(v) for v in np.asarray(res.cart_friction))
            print(f"  cart equation (relative residual {float(res.cart_residual):.4f}"
                  f", moved {1e3 * travel:.1f} mm): ok")
            print(f"    r = ml/(M+m) = {float(res.ratio):.5f} m, F_c/(M+m) = "
                  f"{fcm:.4f} m/s^2, k/(M+m) = {fvm:.4f} 1/s")
        else:
            print(f"  FAILED: cart equation (moved {1e3 * travel:.1f} mm): "
                  f"{rep.cart_reason}; r = ml/(M+m) not identified (the rejected "
                  f"fit gave {float(res.ratio):.5f} m)")
        if rep.derivative_ls is not None:
            d = rep.derivative_ls
            print(f"  route derivative_ls (Savitzky-Golay + least squares): L = "
                  f"{d['length']:.4f} m, c = {d['damping']:.5f} m/s, pole residual "
                  f"{d['pole_residual']:.4f}")
        if rep.gradient is not None:
            print(f"  route gradient (simulator, from psvf): L = "
                  f"{rep.gradient['length']:.4f} m")
        elif rep.validation and rep.gradient_status != st.NOT_AVAILABLE:
            print("  route gradient: FAILED: did not improve on its start")
        if rep.validation:
            v = rep.validation["psvf"]
            print(f"  validation ({rep.validation_model}; the simulator has no pivot "
                  "damping, so c is left out): open-loop prediction from the logged "
                  f"state, RMS error at the horizon over {int(v.n_starts)} starts")
            _print_validation(rep.validation, o.horizons)
        if plot:
            print(f"  plot: {plot}")
