"""One process of the two-process test (tests/test_distributed.py):
``python -m tests.distributed_worker PORT PROCESS_ID NUM_PROCESSES IN OUT CASES`` from
the repository root (CASES: a comma-separated subset of
`tests.distributed_cases.CASES`).

Joins the group, runs every batched function of `jaxpole.distributed` on the inputs in
the ``.npz`` file IN (the same on every process) and writes what it got back, with
its process index, to OUT. The test compares that with the single-process run.
"""

from __future__ import annotations

import sys


def main(argv):
    port, process_id, num_processes, path_in, path_out, cases = argv
    import jaxpole.distributed as dist

    dist.initialize(f"127.0.0.1:{port}", int(num_processes), int(process_id),
                    local_devices=1, timeout=30)

    import jax
    import numpy as np

    from tests.distributed_cases import run_cases

    data = dict(np.load(path_in))
    out = run_cases(dist, data, cases.split(","))
    out["process_index"] = np.array(jax.process_index())
    out["process_count"] = np.array(jax.process_count())
    out["global_devices"] = np.array(jax.device_count())
    out["local_devices"] = np.array(jax.local_device_count())
    np.savez(path_out, **out)
    # a second initialize is refused with a clear message
    try:
        dist.initialize(f"127.0.0.1:{port}", int(num_processes), int(process_id))
    except RuntimeError as err:
        print("second initialize:", err, flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
