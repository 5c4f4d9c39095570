"""The identification pipeline (`jaxpole.sysid.pipeline`) without the CLI, and the
reliability cases of issue 32 for ``jaxpole identify`` and the identify_* library
functions: outputs that are inputs, one figure per log, atomic writes, strict JSON,
``--debug``, malformed pushes and ids, unusual dtypes, file errors naming the file.
"""

import json
import os
import re

import numpy as np
import pytest

from jaxpole import files
from jaxpole.cli import main
from jaxpole.sysid import (
    identify_free_swing,
    identify_friction,
    identify_inertial,
    pipeline,
    status,
)
from jaxpole.sysid import io as sio
from tests import test_sysid_reference as ref
from tests._sysid import identify_cli

pytestmark = pytest.mark.usefixtures("x64_module")


def _strict(text):
    """Parse JSON refusing NaN / Infinity (RFC 8259)."""
    def bad(name):
        raise AssertionError(f"non-strict JSON constant {name}")
    return json.loads(text, parse_constant=bad)


@pytest.fixture(scope="module")
def swing_log():
    """The independent integrator's 2 s swing as a `Trajectory` (clean data)."""
    t, s, f = ref.swing()
    return sio.Trajectory(t=t, x=s[:, 0], x_dot=s[:, 1], theta=s[:, 2],
                          theta_dot=s[:, 3], force=f, source="swing.csv")


@pytest.fixture(scope="module")
def swing_csv(tmp_path_factory, swing_log):
    path = tmp_path_factory.mktemp("swing") / "swing.csv"
    tr = swing_log
    sio.write_trajectory(path, tr.t, tr.x, tr.x_dot, tr.theta, tr.theta_dot, tr.force)
    return str(path)


# ------------------------------------------------------------ the pipeline's reports


def test_identify_log_reports_without_printing(swing_log, capsys):
    opts = pipeline.IdentifyOptions(coulomb=ref.NOMINAL["Fc"],
                                    viscous=ref.NOMINAL["k"])
    report = pipeline.identify_logs([swing_log], opts)
    assert capsys.readouterr().out == ""
    assert report.mode == "inertial" and report.ok
    (log,) = report.logs
    assert log.headline == "psvf" and log.status == status.OK and log.reason == ""
    assert "no validation" in log.headline_reason
    np.testing.assert_allclose(log.estimate.xi, ref.xi(), rtol=0.02)
    # the routes agree with the library functions called directly
    direct = identify_inertial(swing_log.t, swing_log.x, swing_log.x, swing_log.theta,
                               swing_log.theta, swing_log.force,
                               coulomb=ref.NOMINAL["Fc"], viscous=ref.NOMINAL["k"],
                               differentiate=True)
    np.testing.assert_allclose(log.routes["psvf"].xi, np.asarray(direct.xi),
                               rtol=1e-12)
    assert log.routes["psvf"].status == int(direct.status)
    assert set(log.routes) == {"psvf", "derivative_ls"}
    record = _strict(files.dumps(report.as_dict()))
    assert record["inertial"][0]["route"] == "psvf"
    assert record["inertial"][0]["routes"]["psvf"]["status_message"] == "ok"


def test_options_are_checked_with_the_field_named():
    with pytest.raises(ValueError, match="lam"):
        pipeline.IdentifyOptions(lam=0.0)
    with pytest.raises(ValueError, match="window start"):
        pipeline.IdentifyOptions(start=2.0, end=1.0)
    with pytest.raises(TypeError, match="max_relative_std"):
        pipeline.IdentifyOptions(max_relative_std="5 %")


def test_mixed_kinds_of_log_and_too_few_informative_samples(swing_log):
    free = sio.Trajectory(t=swing_log.t, x=swing_log.x, force=0 * swing_log.t,
                          theta=swing_log.theta, source="free.csv")
    with pytest.raises(ValueError, match="mix kinds of log"):
        pipeline.choose_mode([swing_log, free])
    still = sio.Trajectory(t=swing_log.t, x=0 * swing_log.t, force=swing_log.force,
                           theta=np.pi + 0 * swing_log.t, source="still.csv")
    rep = pipeline.identify_log(still)
    assert rep.status == status.RANK_DEFICIENT and not rep.routes
    assert "informative samples" in rep.reason


def test_output_stems_are_distinct_and_deterministic():
    stems = pipeline.output_stems(["a/log.csv", "b/log.csv", "c/other.csv"])
    assert stems == ["a_log", "b_log", "other"]
    assert pipeline.output_stems(["a/log.csv", "a/log.csv"]) == ["a_log_1",
                                                                 "a_log_2"]
    assert pipeline.output_stems(["p.csv#push=0", "p.csv#push=1"]) == ["p_push0",
                                                                       "p_push1"]
    many = pipeline.output_stems(["x/a.csv", "x/a.csv", "x_a_1.csv"])
    assert len(set(many)) == 3


# ------------------------------------------------------------ no output is an input


@pytest.mark.parametrize("how", ["same", "relative", "symlink", "hardlink"])
def test_json_output_that_is_an_input_is_refused_before_any_work(swing_csv, tmp_path,
                                                                 monkeypatch, how,
                                                                 capsys):
    log = tmp_path / "log.csv"
    log.write_bytes(open(swing_csv, "rb").read())
    before = log.read_bytes()
    target = str(log)
    if how == "relative":
        monkeypatch.chdir(tmp_path)
        target = os.path.join(".", "sub", "..", "log.csv")
        (tmp_path / "sub").mkdir()
    elif how == "symlink":
        target = str(tmp_path / "link.csv")
        os.symlink(log, target)
    elif how == "hardlink":
        target = str(tmp_path / "hard.csv")
        os.link(log, target)

    def boom(path):
        raise AssertionError("read before the output check")
    monkeypatch.setattr(sio, "read_any", boom)
    assert identify_cli([str(log), "--json", target]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is one of the inputs" in err and "--json" in err
    assert log.read_bytes() == before


def test_out_folder_holding_an_input_as_estimates_json_is_refused(swing_csv,
                                                                  tmp_path, no_work,
                                                                  capsys):
    log = tmp_path / "estimates.json"
    log.write_bytes(open(swing_csv, "rb").read())
    assert identify_cli([str(log), "--out", str(tmp_path)]) == 2
    assert "is one of the inputs" in capsys.readouterr().err


# ------------------------------------------------------------ atomic, strict writes


class _FullDisk:
    """A file object that writes half of the data, then fails like a full disk."""

    def __init__(self, fh):
        self.fh = fh

    def write(self, data):
        self.fh.write(data[: len(data) // 2])
        raise OSError(28, "No space left on device")

    def __getattr__(self, name):
        return getattr(self.fh, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.fh.close()


def test_a_failed_json_write_leaves_the_old_file_and_no_temporary(swing_csv,
                                                                  tmp_path,
                                                                  monkeypatch,
                                                                  capsys):
    est = tmp_path / "est.json"
    est.write_text('{"old": true}\n')
    real = os.fdopen
    monkeypatch.setattr(files.os, "fdopen", lambda *a, **k: _FullDisk(real(*a, **k)))
    assert identify_cli([swing_csv, "--coulomb", "2.04", "--viscous", "4.26",
                 "--json", str(est)]) == 2
    err = capsys.readouterr().err
    assert "No space left on device" in err and err.count("\n") == 1
    assert str(est) in err
    assert est.read_text() == '{"old": true}\n'
    assert sorted(os.listdir(tmp_path)) == ["est.json"]


def _held_swing(length, n=600, dt=0.01, damping=0.02, g=9.81):
    """A free swing on a held cart: ``L th_dd = g sin th - c th_d`` (theta = 0
    upright), from 0.6 rad off hanging, by RK4 at dt / 20 (NumPy)."""
    def acc(th, w):
        return (g * np.sin(th) - damping * w) / length

    th, w, out, h = np.pi - 0.6, 0.0, [], dt / 20
    for _ in range(n):
        out.append(th)
        for _ in range(20):
            k1 = (w, acc(th, w))
            k2 = (w + h / 2 * k1[1], acc(th + h / 2 * k1[0], w + h / 2 * k1[1]))
            k3 = (w + h / 2 * k2[1], acc(th + h / 2 * k2[0], w + h / 2 * k2[1]))
            k4 = (w + h * k3[1], acc(th + h * k3[0], w + h * k3[1]))
            th += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            w += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    t = dt * np.arange(n)
    return t, np.asarray(out)


def test_two_logs_of_one_name_get_two_figures_and_strict_json(tmp_path, capsys):
    """a/log.csv and b/log.csv: one figure each, named by estimates.json; the held
    cart's NaN figures (ratio, cart residual) are null in strict JSON."""
    lengths = {"a": 0.30, "b": 0.36}
    for d, length in lengths.items():
        t, th = _held_swing(length)
        (tmp_path / d).mkdir()
        z = np.zeros_like(t)
        sio.write_trajectory(tmp_path / d / "log.csv", t, z, z, th,
                             np.gradient(th, t), z)
    out = tmp_path / "val"
    rc = identify_cli([str(tmp_path / "a" / "log.csv"), str(tmp_path / "b" / "log.csv"),
               "--validate", "--out", str(out), "--gradient-iters", "0",
               "--json", str(tmp_path / "est.json")])
    capsys.readouterr()
    assert rc == 0
    assert sorted(os.listdir(out)) == ["a_log_validation.png", "b_log_validation.png",
                                       "estimates.json"]
    text = (out / "estimates.json").read_text()
    assert text == (tmp_path / "est.json").read_text()
    record = _strict(text)["free"]
    assert [r["plot"] for r in record] == [str(out / f"{d}_log_validation.png")
                                           for d in "ab"]
    assert (out / "a_log_validation.png").read_bytes() != (
        out / "b_log_validation.png").read_bytes()
    for r, length in zip(record, lengths.values(), strict=True):
        assert r["source"].endswith(os.path.join("a" if length < 0.33 else "b",
                                                 "log.csv"))
        assert abs(r["length"] / length - 1) < 0.01
        assert r["cart_status"] == status.NOT_AVAILABLE
        assert r["cart_residual"] is None and r["cart_relative_std"] == [None] * 3


# ------------------------------------------------------------ --debug


def test_debug_shows_the_traceback_of_a_user_error(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("time,pos,force\n0,0,1\n")
    assert identify_cli([str(bad)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.count("\n") == 1
    assert main(["identify", str(bad), "--debug"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" in err and "missing column(s)" in err.splitlines()[-1]
    assert main(["--debug", "identify", str(bad)]) == 2
    assert "Traceback" in capsys.readouterr().err


# ------------------------------------------------------------ malformed pushes


def test_identify_friction_says_what_a_push_must_be():
    t = 0.01 * np.arange(40)
    for bad in ([t], (t, t, 3.0), [t, t], [(t, t)], 5, "abc"):
        with pytest.raises(ValueError, match="push"):
            identify_friction(bad)
    with pytest.raises(ValueError, match="must be a push: a .t, x, force."):
        identify_friction([t])
    with pytest.raises(ValueError, match=r"pushes\[0\].x has 5 samples"):
        identify_friction([(t, t[:5], 3.0)], max_duration=0.2)
    gen = ((t, 0.1 * t**2, f) for f in (3.0, 4.0))  # a generator is a sequence too
    assert identify_friction(gen).force.shape == (2,)


@pytest.mark.parametrize("ids, line, what", [
    ("0 0 1.5 1", 4, "push id 1.5"),
    ("0 0 nan 1", 4, "push id nan"),
    ("0 0 inf 1", 4, "push id inf"),
    ("0 1 0 1", 3, "push 0 is interrupted by push 1"),
])
def test_malformed_push_ids_name_the_file_and_line(tmp_path, ids, line, what):
    path = tmp_path / "p.csv"
    rows = [f"{0.01 * i},{0.001 * i},3.0,{p}" for i, p in enumerate(ids.split())]
    path.write_text("t,x,force,push\n" + "\n".join(rows) + "\n")
    with pytest.raises(ValueError) as err:
        sio.read_pushes(str(path))
    msg = str(err.value)
    assert msg.startswith(f"{path}: line {line}: ") and what in msg


# ------------------------------------------------------------ unusual dtypes


def test_unusual_dtypes_give_the_answer_or_a_clear_error(swing_log):
    tr = swing_log
    args = (tr.t, tr.x, tr.x_dot, tr.theta, tr.theta_dot, tr.force)
    want = np.asarray(identify_inertial(*args).xi)
    # objects holding floats and plain lists: the same answer
    same = identify_inertial(tr.t.astype(object), tr.x.tolist(), *args[2:])
    np.testing.assert_array_equal(np.asarray(same.xi), want)
    # float16 data: the answer for those (rounded) numbers
    half = [a.astype(np.float16) for a in args[1:5]]
    got = identify_inertial(tr.t, *half, tr.force)
    np.testing.assert_array_equal(
        np.asarray(got.xi),
        np.asarray(identify_inertial(tr.t, *(a.astype(float) for a in half),
                                     tr.force).xi))
    for bad, name, what in [
        (np.array(["a"] * tr.t.size, object), "x", "non-numeric objects"),
        (tr.x.astype(complex), "x", "complex"),
        (tr.x > 0, "x", "booleans"),
        ([[0.0, 1.0], [2.0]], "x", "could not make an array"),
    ]:
        with pytest.raises(TypeError, match=f"^{name} must be an array of real") as e:
            identify_inertial(tr.t, bad, *args[2:])
        assert what in str(e.value)
    with pytest.raises(TypeError, match="gravity"):
        identify_inertial(*args, gravity="9.81")
    with pytest.raises(ValueError, match="coulomb"):
        identify_inertial(*args, coulomb=-1.0)
    with pytest.raises(TypeError, match="theta must be an array of real"):
        identify_free_swing(tr.t, tr.x, tr.theta.astype(complex))
    # integers (sample numbers, encoder counts) are numbers too: same answer
    t_int = np.arange(tr.t.size)
    x_int = (1e4 * tr.x).astype(np.int32)
    got = identify_free_swing(t_int, x_int, tr.theta)
    want = identify_free_swing(t_int.astype(float), x_int.astype(float), tr.theta)
    np.testing.assert_array_equal(float(got.length), float(want.length))
    pushes = [(t_int[:40], np.arange(40) ** 2, f) for f in (3, 4)]
    floats = [tuple(np.asarray(a, float) for a in p) for p in pushes]
    np.testing.assert_array_equal(np.asarray(identify_friction(pushes).kp),
                                  np.asarray(identify_friction(floats).kp))


# ------------------------------------------------------------ file errors


def test_file_errors_name_the_file_and_line(tmp_path, swing_csv, capsys):
    binary = tmp_path / "binary.csv"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    with pytest.raises(ValueError, match=f"^{re.escape(str(binary))}: not a text"):
        sio.read_any(str(binary))
    nul = tmp_path / "nul.csv"
    nul.write_bytes(b"t,x,force\n0,0\x00,1\n")
    with pytest.raises(ValueError, match=f"^{re.escape(str(nul))}: line 2"):
        sio.read_any(str(nul))
    xml = tmp_path / "params.xml"
    xml.write_text("<params M1='11'")
    rig = tmp_path / "rig.csv"
    rig.write_text("Time,PWM,X,Xdot,Theta,Thetadot\n0,0.1,0,0,3.1,0\n")
    with pytest.raises(ValueError, match=f"^{re.escape(str(xml))}: invalid XML"):
        sio.read_complexpendulum(str(rig))
    xml.write_text("<params M1='eleven' M0='0'/>")
    with pytest.raises(ValueError,
                       match=f"^{re.escape(str(xml))}: attribute M1='eleven'"):
        sio.read_complexpendulum(str(rig))
    # a NaN and a time step out of line, through the command: file and line named
    lines = open(swing_csv).read().splitlines()
    for n, (row, what) in enumerate([(5, "x is nan at sample 4 (line 6)"),
                                     (9, "time does not increase at sample 8 "
                                         "(line 10)")]):
        cells = lines[row].split(",")
        if "nan" in what:
            cells[1] = "nan"
        else:
            cells[0] = "0.0"
        bad = tmp_path / f"bad{n}.csv"
        bad.write_text("\n".join(lines[:row] + [",".join(cells)] + lines[row + 1:]))
        assert identify_cli([str(bad)]) == 2
        err = capsys.readouterr().err
        assert f"{bad}: {what}" in err, err
