"""Scale-out with jax.distributed: two local processes (CPU collectives over gloo)
give the single-process results bit for bit; misconfiguration fails with a message.

The multi-process tests launch ``python -m tests.distributed_worker`` twice on
localhost with a free port; every wait has a timeout, so a broken cluster fails the
test instead of hanging it.
"""

import os
import socket
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpole.distributed as dist
from tests import distributed_cases as cases

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
WAIT = 240  # [s] for a worker to finish (they take seconds; the machine is shared)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env():
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONUNBUFFERED="1")
    env.pop("XLA_FLAGS", None)  # one CPU device per process (local_devices=1)
    return env


def _python(*args, **kw):
    return subprocess.Popen([sys.executable, *args], cwd=ROOT, env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, **kw)


def _finish(proc, timeout=WAIT):
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"worker did not finish within {timeout} s:\n{err[-3000:]}")
    return proc.returncode, out, err


def _two_processes_match_one(tmp_path, which):
    data = cases.make_inputs(which)
    path_in = str(tmp_path / "in.npz")
    np.savez(path_in, **data)
    port = _free_port()
    outs = [str(tmp_path / f"out{i}.npz") for i in range(2)]
    procs = [
        _python("-m", "tests.distributed_worker", str(port), str(i), "2", path_in,
                outs[i], ",".join(which))
        for i in range(2)
    ]
    try:
        want = cases.reference(data, which)  # meanwhile, in this process
    finally:
        results = [_finish(p) for p in procs]
    for i, (rc, out, err) in enumerate(results):
        assert rc == 0, f"process {i} failed:\n{err[-3000:]}"
        assert "initialize was already called in this process" in out
    for i, path in enumerate(outs):
        got = dict(np.load(path))
        assert int(got["process_index"]) == i
        assert int(got["process_count"]) == 2
        assert int(got["global_devices"]) == 2 and int(got["local_devices"]) == 1
        assert set(want) <= set(got)
        for name, value in want.items():
            assert got[name].shape == value.shape, name
            np.testing.assert_array_equal(got[name], value, err_msg=name)


@pytest.mark.default_compile
def test_two_processes_equal_one_process(tmp_path):
    """Batched evaluation (5 plants, padded to 6) and multi-seed training (3 seeds)
    over two processes: every process gets the whole result, bit for bit the
    single-process one."""
    _two_processes_match_one(tmp_path, ("evaluate", "train"))


@pytest.mark.slow
def test_two_processes_identification_equal_one_process(tmp_path):
    """Batched friction and inertial identification (3 experiments) likewise."""
    _two_processes_match_one(tmp_path, ("friction", "inertial"))


def test_one_process_map_batch_pads_or_refuses():
    """Without initialize the global mesh is the local one (2 devices here)."""
    n = dist.global_mesh().devices.size
    x = jnp.arange(2 * n + 1, dtype=jnp.float32)

    def fn(batch):
        return {"y": jnp.sin(batch["x"]) * batch["w"], "i": batch["k"] + 1}

    batch = {"x": x, "w": jnp.float32(2.0), "k": jnp.arange(x.shape[0])}
    if n > 1:
        with pytest.raises(ValueError, match=rf"batch size {2 * n + 1} is not a "
                           rf"multiple of the {n} devices.*pad=True"):
            dist.map_batch(fn, batch)
    got = dist.map_batch(fn, batch, pad=True)
    want = jax.jit(fn)(batch)
    assert isinstance(got["y"], np.ndarray) and got["y"].shape == (2 * n + 1,)
    np.testing.assert_array_equal(got["y"], want["y"])
    np.testing.assert_array_equal(got["i"], want["i"])
    with pytest.raises(ValueError, match="disagree on the leading"):
        dist.map_batch(fn, {"x": x, "w": x[:2], "k": x})
    assert dist.padded_size(2 * n + 1) == 3 * n


def test_one_process_train_seeds_and_evaluate_equal_plain_calls():
    data = cases.make_inputs(("evaluate", "train"))
    got = cases.run_cases(dist, data, ("evaluate", "train"))
    want = cases.reference(data, ("evaluate", "train"))
    assert set(got) == set(want)
    for name, value in want.items():
        np.testing.assert_array_equal(got[name], value, err_msg=name)


def test_padding_keeps_the_episode_keys():
    """`evaluate` pads: the real episodes' keys are those of the unpadded batch."""
    key = jax.random.key(7)
    np.testing.assert_array_equal(
        jax.random.key_data(jax.random.split(key, 8)[:5]),
        jax.random.key_data(jax.random.split(key, 5)),
    )


def test_evaluate_bad_arguments():
    from jaxpole.controllers.base import make_linear_feedback
    from jaxpole.params import CartPoleParams, sample_params

    ctrl = make_linear_feedback(cases.GAIN)
    key = jax.random.key(0)
    with pytest.raises(ValueError, match="shard= is not an option"):
        dist.evaluate(ctrl, sample_params(key, n=2), key, shard=True)
    with pytest.raises(ValueError, match=r"one leading axis \(B,\)"):
        dist.evaluate(ctrl, CartPoleParams(), key)
    with pytest.raises(ValueError, match=r"states0 must have shape \(2, 4\)"):
        dist.evaluate(ctrl, sample_params(key, n=2), key, states0=np.zeros((3, 4)))


@pytest.mark.parametrize(
    "args, kwargs, error, match",
    [
        (("localhost", 2, 0), {}, ValueError, "coordinator_address must be 'host:"),
        (("localhost:0", 2, 0), {}, ValueError, "port in 1-65535"),
        ((None, 2, 0), {}, ValueError, "coordinator_address"),
        (("127.0.0.1:1234", 0, 0), {}, ValueError, r"num_processes = 0 must be >= 1"),
        (("127.0.0.1:1234", 2, 2), {}, ValueError, r"process_id = 2 must be in \[0, 1"),
        (("127.0.0.1:1234", 2, -1), {}, ValueError, r"process_id = -1 must be in"),
        (("127.0.0.1:1234", 2.0, 0), {}, TypeError, "num_processes must be an int"),
        (("127.0.0.1:1234", 2, True), {}, TypeError, "process_id must be an int"),
        (("127.0.0.1:1234", 2, 0), {"timeout": 0}, ValueError, "timeout = 0"),
        (("127.0.0.1:1234", 2, 0), {"timeout": float("nan")}, ValueError, "timeout"),
        (("127.0.0.1:1234", 2, 0), {"local_devices": 0}, ValueError,
         "local_devices = 0 must be >= 1"),
    ],
)
def test_initialize_rejects_bad_arguments(args, kwargs, error, match):
    with pytest.raises(error, match=match):
        dist.initialize(*args, **kwargs)
    assert not dist.is_initialized()


def test_initialize_after_jax_started_is_refused():
    jax.devices()  # this test process has started JAX's backend
    with pytest.raises(RuntimeError, match="must run before any JAX computation"):
        dist.initialize(f"127.0.0.1:{_free_port()}", 1, 0)
    assert not dist.is_initialized()


def test_unreachable_coordinator_fails_within_the_timeout():
    code = ("import jaxpole.distributed as d; "
            f"d.initialize('127.0.0.1:{_free_port()}', 2, 1, timeout=1)")
    rc, _, err = _finish(_python("-c", code), timeout=60)
    assert rc == 1
    last = err.strip().splitlines()[-1]
    assert last.startswith("TimeoutError: jaxpole.distributed.initialize: "
                           "coordinator 127.0.0.1:")
    assert "not reachable within timeout = 1 s" in last


def test_missing_peer_exits_with_a_message_not_a_hang():
    code = ("import jaxpole.distributed as d; "
            f"d.initialize('127.0.0.1:{_free_port()}', 2, 0, timeout=2)")
    rc, _, err = _finish(_python("-c", code), timeout=60)
    assert rc == dist.EXIT_TIMEOUT
    assert ("process 0: not all 2 processes joined" in err
            and "within timeout = 2 s" in err)


def test_shard_replicate_gather_keep_typed_keys_and_values():
    keys = jax.random.split(jax.random.key(3), 4)
    tree = {"keys": keys, "x": np.arange(8.0).reshape(4, 2), "c": np.float32(2.0)}
    for placed in (dist.shard(tree)[0], dist.replicate(tree)):
        back = dist.gather(placed)
        assert jax.dtypes.issubdtype(back["keys"].dtype, jax.dtypes.prng_key)
        np.testing.assert_array_equal(
            jax.random.key_data(back["keys"]), jax.random.key_data(keys)
        )
        np.testing.assert_array_equal(back["x"], tree["x"])
        assert float(back["c"]) == 2.0
