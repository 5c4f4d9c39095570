"""Shared fixtures. Numerics tests opt into float64 with the ``x64`` fixture."""

import os

# two host devices (tests/test_distributed.py); XLA:CPU's fusion emitters off: the
# older emitters compile the tests' programs in about two thirds of the time (an
# MPC step 7.8 -> 5.0 s, a tiny pair 38 -> 28 s). Results agree to rounding, but
# two programs that fuse differently may differ in the last bit: the claims about
# XLA's default compilation (``@pytest.mark.default_compile``: bit-equal programs,
# fused accuracy) run with its defaults in a fresh process
# (tests/test_default_compile.py).
FAST_EMITTERS = "--xla_cpu_use_fusion_emitters=false"
os.environ.setdefault("XLA_FLAGS",
                      f"--xla_force_host_platform_device_count=2 {FAST_EMITTERS}")
# hermetic: no persistent compilation cache, in this process or in the CLI
# sub-processes the tests start (the CLI switches it on by default: jaxpole.cache)
os.environ["JAXPOLE_CACHE_DIR"] = "off"
# the tests' programs are small and run briefly: XLA's optimisation passes cost more
# than they save (a third of a compile-bound test's time). What the tests check
# holds either way, but for the claims about XLA's default compilation
# (``default_compile``, as above). JAX_DISABLE_MOST_OPTIMIZATIONS=0 runs the whole
# suite optimised; CLI sub-processes inherit the setting.
os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")

import jax  # noqa: E402
import pytest  # noqa: E402

SHARED = os.path.join(os.path.dirname(__file__), "..", "..", "shared")


def suite_compile() -> bool:
    """Whether this process compiles with the suite's settings, not XLA's defaults:
    the fast emitters or most optimisations off (module comments)."""
    return (FAST_EMITTERS in os.environ.get("XLA_FLAGS", "")
            or os.environ.get("JAX_DISABLE_MOST_OPTIMIZATIONS") == "1")


def pytest_collection_modifyitems(config, items):
    if not suite_compile():
        return
    skip = pytest.mark.skip(reason="a claim about XLA's default compilation: run in "
                            "a fresh process by tests/test_default_compile.py")
    for item in items:
        if item.get_closest_marker("default_compile"):
            item.add_marker(skip)


@pytest.fixture
def x64():
    """Run the test in float64 (restored afterwards)."""
    with jax.enable_x64(True):
        yield


@pytest.fixture(scope="module")
def x64_module():
    """Float64 for a whole test module, module-scoped fixtures included; use with
    ``pytestmark = pytest.mark.usefixtures("x64_module")``."""
    with jax.enable_x64(True):
        yield


@pytest.fixture(scope="session")
def shared_data_dir():
    """``../shared/data`` beside the checkout (skips the test when absent)."""
    path = os.path.abspath(os.path.join(SHARED, "data"))
    if not os.path.isdir(path):
        pytest.skip(f"shared data not found at {path}")
    return path


@pytest.fixture(scope="session")
def tiny_finished(tmp_path_factory):
    """`tests._tiny.finished_runs`: the tiny run finished (``full``) and its first
    half (``half``), trained once per test process; tests read them or change
    copies (`tests._tiny.copy_run`)."""
    from tests._tiny import finished_runs

    return finished_runs(str(tmp_path_factory.mktemp("tiny_runs")))


@pytest.fixture
def no_work(monkeypatch):
    """Fail the test if a log is read (`jaxpole.sysid.io.read_any`): the checks of
    the options and paths must come first."""
    from jaxpole.sysid import io as sio

    def boom(path):
        raise AssertionError(f"read {path} before checking the options")

    monkeypatch.setattr(sio, "read_any", boom)
