"""``jaxpole identify`` misuse (issue 19) and float32 friction (issue 17).

Every misuse: one line on stderr naming the option, its value and what is allowed,
exit status 2, no traceback, and nothing computed before the check.
"""

import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from jaxpole.sysid import identify_friction, status
from jaxpole.sysid import io as sio
from tests import test_sysid_reference as ref
from tests._sysid import identify_cli


@pytest.fixture
def pushes_csv(tmp_path):
    t = 0.01 * np.arange(40)
    path = tmp_path / "p.csv"
    sio.write_trajectory(path, t, 0.1 * t**2, 0.2 * t, np.pi + 0 * t, 0 * t,
                         np.full(40, 3.0))
    return str(path)


@pytest.mark.parametrize("option, value, allowed", [
    ("--pole-ratio", "nan", "finite number >= 0"),
    ("--pole-ratio", "inf", "finite number >= 0"),
    ("--pole-ratio", "-1", "finite number >= 0"),
    ("--max-relative-rms", "nan", "finite number > 0"),
    ("--max-relative-rms", "0", "finite number > 0"),
    ("--max-relative-residual", "nan", "finite number > 0"),
    ("--max-duration", "-2", "finite number > 0"),
    ("--lam", "abc", "not a number"),
    ("--coulomb", "-0.5", "finite number >= 0"),
    ("--min-excitation", "inf", "finite number >= 0"),
    ("--horizons", "0.2,nan", "seconds in (0, 60]"),
    ("--gradient-iters", "2.5", "integer"),
    ("--window", "3", "START:END"),
    ("--window", "5:1", "must be before its end"),
])
def test_bad_option_values_are_one_line_before_any_work(pushes_csv, no_work, capsys,
                                                         option, value, allowed):
    assert identify_cli([pushes_csv, option, value]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("jaxpole identify: error: ")
    assert allowed in err
    if option != "--window" or ":" not in value:
        assert option in err and value in err


def test_json_and_out_paths_refused_before_any_work(pushes_csv, tmp_path, no_work,
                                                    capsys):
    assert identify_cli([pushes_csv, "--json", str(tmp_path)]) == 2
    assert "--json" in capsys.readouterr().err
    afile = tmp_path / "f.txt"
    afile.write_text("x")
    assert identify_cli([pushes_csv, "--json", str(afile / "e.json")]) == 2
    assert "is not a directory" in capsys.readouterr().err
    assert identify_cli([pushes_csv, "--out", str(afile)]) == 2
    assert "is a file; allowed: a directory" in capsys.readouterr().err
    assert identify_cli([pushes_csv, "--validate"]) == 2
    assert "--validate needs --out" in capsys.readouterr().err
    if os.geteuid() != 0:  # root may write anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        assert identify_cli([pushes_csv, "--json", str(ro / "e.json")]) == 2
        assert "cannot write in" in capsys.readouterr().err


def test_ragged_row_reported_with_line_and_counts(tmp_path, capsys):
    bad = tmp_path / "ragged.csv"
    bad.write_text("t,x,force\n0,0,1\n0.01,0.1\n0.02,0.2,1\n")
    with pytest.raises(ValueError, match=r"line 3 is ragged: 2 field\(s\), expected 3"):
        sio.read_pushes(str(bad))
    assert identify_cli([str(bad)]) == 2
    assert "ragged" in capsys.readouterr().err
    text = tmp_path / "text.csv"
    text.write_text("t,x,force\n0,0,1\n0.01,a,1\n")
    with pytest.raises(ValueError, match="line 3: non-numeric entry 'a'"):
        sio.read_pushes(str(text))


def test_misuse_through_the_real_command_has_no_traceback(pushes_csv):
    out = subprocess.run([sys.executable, "-m", "jaxpole", "identify", pushes_csv,
                          "--pole-ratio", "nan"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    assert out.stderr.strip().splitlines()[-1].startswith("jaxpole identify: error:")
    assert "--pole-ratio nan" in out.stderr


# ------------------------------------------------------------- float32 friction


def _cart_pushes():
    """Clean constant-force pushes of the independent stick-slip reference cart with
    a negligible pole (m = 1e-6 kg): the paper's Eq. (10) holds exactly."""
    p = dict(ref.NOMINAL, m=1e-6, J=1e-9)
    return [(t, x, f) for t, x, f, _ in ref.pushes([3.0, 3.6, 4.2, 4.8, 5.4, 6.0],
                                                   p=p)], p


@pytest.mark.parametrize("x64", [False, True], ids=["float32", "float64"])
def test_friction_without_theta_within_0p1_percent(x64):
    """Issue 17: float32 used to give [0, 0, 0] RANK_DEFICIENT (every curve fit
    NOT_CONVERGED: the cosine test divided 0 by a float32-underflowed 1e-300 for the
    fixed pole-ratio column, and could not be met at rounding noise)."""
    pushes, p = _cart_pushes()
    truth = np.array([p["M"] + p["m"], p["Fc"], p["k"]])
    with jax.enable_x64(x64):
        res = identify_friction(pushes)
        assert int(res.status) == status.OK and res.headline == "curve_fit"
        assert np.all(np.asarray(res.push_status) == 0)
        for r in res.routes().values():
            np.testing.assert_allclose(np.asarray(r.kp), truth, rtol=1e-3)


def test_friction_float32_equals_float64():
    pushes, _ = _cart_pushes()
    kp32 = np.asarray(identify_friction(pushes).kp)
    with jax.enable_x64(True):
        kp64 = np.asarray(identify_friction(pushes).kp)
    np.testing.assert_allclose(kp32, kp64, rtol=1e-4)  # measured 1e-6


def test_headline_falls_back_to_the_route_that_succeeded():
    """A curve fit that cannot converge (no LM iterations allowed, and a threshold no
    push meets) leaves the transfer-function route as the headline."""
    pushes, p = _cart_pushes()
    with jax.enable_x64(True):
        res = identify_friction(pushes, n_iter=0)
        cf, tf = res.curve_fit, res.transfer_function
        if int(cf.status) == status.OK:
            pytest.skip("the start point already met the optimality test")
        assert int(tf.status) == status.OK
        assert res.headline == "transfer_function" and int(res.status) == status.OK
        np.testing.assert_array_equal(np.asarray(res.kp), np.asarray(tf.kp))
