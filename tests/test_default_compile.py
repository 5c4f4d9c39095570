"""The tests marked ``default_compile`` (bit-equality of two differently built
programs, fused accuracy) under XLA's default compilation: in a fresh process
without the suite's compile settings (tests/conftest.py), as users run jaxpole."""

import os
import subprocess
import sys

import pytest

from tests.conftest import FAST_EMITTERS, suite_compile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_bit_equalities_hold_under_the_default_compilation(request):
    ids = [item.nodeid for item in request.session.items
           if item.get_closest_marker("default_compile")]
    if not suite_compile() or not ids:
        pytest.skip("nothing to run apart: they ran in this process" if ids
                    else "no default_compile test selected")
    flags = os.environ["XLA_FLAGS"].replace(FAST_EMITTERS, "").strip()
    env = dict(os.environ, XLA_FLAGS=flags, JAX_DISABLE_MOST_OPTIMIZATIONS="0")
    env.pop("PYTEST_ADDOPTS", None)
    run = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
         "-p", "no:xdist", *ids], cwd=ROOT, env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout[-6000:] + run.stderr[-2000:]
    assert f"{len(ids)} passed" in run.stdout, run.stdout[-2000:]
