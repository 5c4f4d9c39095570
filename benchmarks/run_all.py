"""Run every benchmark script (bench_*.py) in its own process; merge their JSON.

python -m benchmarks [--json benchmarks/results.json] [--only NAME ...]
(= python benchmarks/run_all.py ...)
"""

from __future__ import annotations

import argparse
import glob
import os
import subprocess
import sys


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks",
                                 description=__doc__.splitlines()[0])
    ap.add_argument(
        "--json", default=os.path.join(os.path.dirname(__file__), "results.json")
    )
    ap.add_argument("--only", nargs="*", help="benchmark names, e.g. simulate sysid")
    args = ap.parse_args(argv)
    here = os.path.dirname(os.path.abspath(__file__))
    scripts = sorted(glob.glob(os.path.join(here, "bench_*.py")))
    if args.only:
        scripts = [s for s in scripts if os.path.basename(s)[6:-3] in set(args.only)]
    failed = []
    for script in scripts:
        print(f"== {os.path.basename(script)}", flush=True)
        rc = subprocess.call([sys.executable, script, "--json", args.json])
        if rc:
            failed.append(os.path.basename(script))
    print(f"results in {args.json}" + (f"; FAILED: {failed}" if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
