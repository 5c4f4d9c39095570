"""``jaxpole identify FILE...``: identification of recorded data, with diagnostics.

Each FILE is a jaxpole trajectory/pushes CSV or a complexpendulum CSV (see
`jaxpole.sysid.io`). In ``--mode friction`` (the default when every push has a constant
force) all pushes of all files go into one friction identification (Sec. 2.2); in
``--mode inertial`` each file is one swing for `identify_inertial` (Sec. 2.3), with the
friction model of ``--coulomb/--viscous`` subtracted. Exit status 0 when every estimate
has status ok, 1 otherwise, 2 on unreadable input.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "identify",
        help="identify friction / inertial parameters from recorded CSV data",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    p.add_argument("files", nargs="+", metavar="FILE", help="CSV file(s)")
    p.add_argument("--mode", choices=("auto", "friction", "inertial"), default="auto")
    p.add_argument("--no-theta", action="store_true",
                   help="friction: ignore theta (the paper's routes only)")
    p.add_argument("--pole-ratio", type=float, default=None,
                   help="friction: fix r = ml/(M+m) [m] in the pole correction")
    p.add_argument("--max-duration", type=float, default=None,
                   help="friction: use only the first SECONDS of each push")
    p.add_argument("--max-relative-rms", type=float, default=0.01,
                   help="friction: poor-fit threshold, RMS / travel (default 0.01)")
    p.add_argument("--lam", type=float, default=10.0,
                   help="inertial: filter constant lambda [1/s] (default 10)")
    p.add_argument("--gravity", type=float, default=9.81)
    p.add_argument("--coulomb", type=float, default=0.0,
                   help="inertial: Coulomb friction F_c [N] to subtract")
    p.add_argument("--viscous", type=float, default=0.0,
                   help="inertial: viscous friction k [N s/m] to subtract")
    p.add_argument("--recorded-velocities", action="store_true",
                   help="inertial: use the recorded velocities instead of central "
                        "differences of the positions")
    p.add_argument("--method", choices=("exact", "paper"), default="exact",
                   help="inertial: filter discretisation (default exact)")
    p.add_argument("--json", metavar="PATH", default=None,
                   help="also write the estimates to PATH as JSON")
    p.set_defaults(func=run)


def _is_constant(force) -> bool:
    f = np.asarray(force, float)
    return bool(np.all(np.abs(f - f[0]) <= 1e-9 * max(1.0, abs(f[0]))))


def _friction(args, trajs, out) -> int:
    from jaxpole.sysid.friction import identify_friction
    from jaxpole.sysid.status import status_message

    with_theta = not args.no_theta and all(t.theta is not None for t in trajs)
    pushes = [t.push(with_theta=with_theta) for t in trajs]
    res = identify_friction(pushes, pole_ratio=args.pole_ratio,
                            use_theta=with_theta, max_duration=args.max_duration,
                            max_relative_rms=args.max_relative_rms)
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
    print(f"\nestimate: M+m = {float(res.total_mass):.4f} kg, "
          f"F_c = {float(res.coulomb):.4f} N, k = {float(res.viscous):.4f} N s/m "
          f"({'curve_fit_com' if res.corrected else 'curve_fit'}; "
          f"{status_message(int(res.status))})")
    out["friction"] = dict(total_mass=float(res.total_mass),
                           coulomb=float(res.coulomb), viscous=float(res.viscous),
                           status=int(res.status), routes=routes, pushes=pushes_out)
    return 0 if int(res.status) == 0 else 1


def _inertial(args, trajs, out) -> int:
    from jaxpole.sysid.inertial import identify_inertial
    from jaxpole.sysid.status import status_message

    rc = 0
    out["inertial"] = []
    print("inertial identification (Sec. 2.3, partial state-variable filter, "
          f"lambda = {args.lam:g} 1/s, {args.method} discretisation)")
    for tr in trajs:
        missing = [n for n in ("x_dot", "theta", "theta_dot")
                   if getattr(tr, n) is None]
        if missing:
            raise ValueError(f"{tr.source}: inertial identification needs columns "
                             f"{missing}")
        res = identify_inertial(tr.t, tr.x, tr.x_dot, tr.theta, tr.theta_dot,
                                tr.force, args.gravity, lam=args.lam,
                                coulomb=args.coulomb, viscous=args.viscous,
                                method=args.method,
                                differentiate=not args.recorded_velocities)
        xi = np.asarray(res.xi)
        code = int(res.status)
        print(f"{tr.source}: xi = [M+m, ml, J+ml^2] = [{xi[0]:.5f}, {xi[1]:.5f}, "
              f"{xi[2]:.6f}]  residual {float(res.relative_residual):.3g} (relative), "
              f"cond {float(res.condition):.3g}, rows {int(res.n_rows)}: "
              f"{status_message(code)}")
        out["inertial"].append(dict(source=tr.source, xi=xi.tolist(), status=code,
                                    condition=float(res.condition),
                                    relative_residual=float(res.relative_residual)))
        rc = max(rc, 0 if code == 0 else 1)
    return rc


def run(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxpole.sysid.io import read_any

    try:
        trajs = [tr for path in args.files for tr in read_any(path)]
        mode = args.mode
        if mode == "auto":
            mode = ("friction" if all(_is_constant(t.force) for t in trajs)
                    else "inertial")
        out: dict = {}
        rc = _friction(args, trajs, out) if mode == "friction" else _inertial(
            args, trajs, out)
    except (ValueError, OSError) as err:
        print(f"jaxpole identify: error: {err}", file=sys.stderr)
        return 2
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)
    return rc


def main(argv=None) -> int:  # pragma: no cover - convenience
    parser = argparse.ArgumentParser(prog="jaxpole")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)
