"""Scale-out benchmark: batched evaluation over two processes (`jaxpole.distributed`,
CPU collectives over gloo, one CPU device each) against one process, in one run.

B Table-3 plants x 20 s at 100 Hz, LQR state feedback from a small tilt, RK4 with
exact friction (`jaxpole.evaluate.evaluate`). Baselines, timed first in this process
(two XLA CPU devices): the plain call on one device, and with ``shard=True`` on both.
Then two worker processes on localhost run `jaxpole.distributed.evaluate` on the same
plants; their steady-state time is the slower process's median of ``--repeats`` calls
(all processes start each call together). The result must equal the single-process
one bit for bit (reported as ``equal``). Compile time apart.

    python benchmarks/bench_distributed.py [--batch 2048] [--repeats 3] [--json PATH]
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

GAIN = [-4.4721, -6.3036, -49.6229, -10.8670]
DURATION, DT = 20.0, 0.01


def _inputs(batch):
    import jax
    import numpy as np

    from jaxpole.controllers.base import make_linear_feedback
    from jaxpole.params import sample_params

    plants = sample_params(jax.random.key(0), n=batch)
    states0 = np.zeros((batch, 4), np.float32)
    states0[:, 2] = np.random.default_rng(0).uniform(-0.15, 0.15, batch)
    return make_linear_feedback(np.array(GAIN)), plants, states0, jax.random.key(1)


def _timed(fn, repeats, barrier=None):
    import jax

    t0 = time.perf_counter()
    out = jax.block_until_ready(fn())
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        if barrier:
            barrier()
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return out, compile_s, statistics.median(times)


def worker(port, process_id, num_processes, batch, repeats, path):
    import jaxpole.distributed as dist

    dist.initialize(f"127.0.0.1:{port}", num_processes, process_id, local_devices=1,
                    timeout=120)
    import numpy as np
    from jax.experimental import multihost_utils

    ctrl, plants, states0, key = _inputs(batch)
    out, compile_s, run_s = _timed(
        lambda: dist.evaluate(ctrl, plants, key, states0=states0, duration=DURATION,
                              dt=DT),
        repeats,
        barrier=lambda: multihost_utils.sync_global_devices("bench"),
    )
    np.savez(path, compile_s=compile_s, run_s=run_s,
             **{f: getattr(out, f) for f in out.__dataclass_fields__})


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, default=2048)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None)
    ap.add_argument("--worker", nargs=3, type=int, metavar=("PORT", "ID", "N"),
                    help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        return worker(*args.worker, args.batch, args.repeats, args.out)

    from jaxpole.parallel import use_all_cpu_cores

    use_all_cpu_cores()
    import jax
    import numpy as np
    from common import device_report, entry, write_json

    from jaxpole.evaluate import evaluate

    print(f"device: {device_report()}")
    print(f"evaluation: {args.batch} plants x {DURATION} s at dt={DT}, RK4, exact "
          "friction, float32")
    ctrl, plants, states0, key = _inputs(args.batch)
    kw = dict(states0=states0, duration=DURATION, dt=DT)
    one, one_c, one_s = _timed(lambda: evaluate(ctrl, plants, key, **kw), args.repeats)
    _, both_c, both_s = _timed(lambda: evaluate(ctrl, plants, key, shard=True, **kw),
                               args.repeats)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)
    with tempfile.TemporaryDirectory() as tmp:
        outs = [os.path.join(tmp, f"out{i}.npz") for i in range(2)]
        procs = [
            subprocess.Popen(
                [sys.executable, os.path.abspath(__file__), "--worker", str(port),
                 str(i), "2", "--batch", str(args.batch), "--repeats",
                 str(args.repeats), "--out", outs[i]],
                env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            )
            for i in range(2)
        ]
        for p in procs:
            log, _ = p.communicate(timeout=1800)
            if p.returncode:
                raise SystemExit(f"worker failed ({p.returncode}):\n{log[-3000:]}")
        res = [dict(np.load(o)) for o in outs]
    two_s = max(float(r["run_s"]) for r in res)
    two_c = max(float(r["compile_s"]) for r in res)
    equal = all(
        np.array_equal(r[f], np.asarray(getattr(one, f)), equal_nan=True)
        for r in res for f in one.__dataclass_fields__
    )
    print(f"1 process, 1 device:  {one_s:.3f} s (compile {one_c:.1f} s)")
    print(f"1 process, {jax.device_count()} devices: {both_s:.3f} s "
          f"(compile {both_c:.1f} s)")
    print(f"2 processes x 1 device (jaxpole.distributed): {two_s:.3f} s "
          f"(compile {two_c:.1f} s); x{one_s / two_s:.2f} vs 1 device, "
          f"x{both_s / two_s:.2f} vs 1 process on {jax.device_count()} devices; "
          f"results equal to one process bit for bit: {equal}")
    rate = lambda t: args.batch / t  # noqa: E731  episodes/s
    name = f"distributed_evaluate_B{args.batch}"
    entries = [
        entry(f"{name}_2proc_vs_1device", rate(two_s), "episodes/s",
              "one_process_one_device", rate(one_s)),
        entry(f"{name}_2proc_vs_1proc_2devices", rate(two_s), "episodes/s",
              "one_process_two_devices_sharded", rate(both_s)),
        entry(f"{name}_2proc_equal_to_1proc", float(equal), "bool", "none", None),
        entry(f"{name}_2proc_compile", two_c, "s", "none", None),
    ]
    write_json(args.json, entries)
    if not equal:
        raise SystemExit("two-process results differ from the single-process run")


if __name__ == "__main__":
    main()
