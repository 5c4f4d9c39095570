"""Data I/O, the ``jaxpole identify`` CLI and the real complexpendulum pushes."""

import json
import os
import re

import numpy as np
import pytest

from jaxpole.sysid import identify_friction, status
from jaxpole.sysid import io as sio
from tests import test_sysid_reference as ref
from tests._sysid import identify_cli

FILES = ("Beschl006.csv", "Beschl008.csv", "Beschl.csv", "Beschl012.csv")


pytestmark = pytest.mark.usefixtures("x64_module")


@pytest.fixture(scope="module")
def rig(shared_data_dir):
    d = os.path.join(shared_data_dir, "complexpendulum")
    return [sio.read_complexpendulum(os.path.join(d, f)) for f in FILES]


# ---------------------------------------------------------------------------- CSV


def test_trajectory_roundtrip_and_pushes_format(tmp_path):
    t = 0.01 * np.arange(30)
    cols = [t, np.sin(t), np.cos(t), np.pi + 0.1 * t, np.full(30, 0.1), np.full(30, 3.)]
    path = tmp_path / "traj.csv"
    sio.write_trajectory(path, *cols)
    tr = sio.read_trajectory(str(path))
    for got, want in zip((tr.t, tr.x, tr.x_dot, tr.theta, tr.theta_dot, tr.force),
                         cols, strict=True):
        np.testing.assert_array_equal(got, want)  # repr() round-trips floats exactly
    pushes = tmp_path / "pushes.csv"
    sio.write_trajectory(pushes, *[np.concatenate([c, c]) for c in cols],
                         push=np.repeat([0, 1], 30))
    assert sio.detect_format(str(pushes)) == "pushes"
    parts = sio.read_pushes(str(pushes))
    assert len(parts) == 2 and parts[1].t.shape == (30,)
    assert len(parts[0].push()) == 4 and len(parts[0].push(with_theta=False)) == 3


def test_missing_and_misnamed_columns_are_named(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("t,X,x_dot,theta,force\n0,0,0,3.1,1\n0.01,0,0,3.1,1\n")
    with pytest.raises(ValueError) as err:
        sio.read_trajectory(str(path))
    msg = str(err.value)
    assert "missing column(s) ['x', 'theta_dot']" in msg
    assert "'x' (found 'X'?)" in msg and "found ['t', 'X'" in msg
    cp = tmp_path / "rig.csv"
    cp.write_text("Time,PWM,X,Xdot,Theta\n0,0.1,0,0,3.1\n")
    with pytest.raises(ValueError, match=re.escape("missing column(s) ['Thetadot']")):
        sio.read_complexpendulum(str(cp), gain=1.0, offset=0.0)
    cp.write_text("Time,PWM,X,Xdot,Theta,Thetadot\n0,0.1,0,0,3.1,0\n")
    with pytest.raises(ValueError, match="needs M1 and M0"):
        sio.read_complexpendulum(str(cp))


def test_unreadable_tables(tmp_path):
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(ValueError, match="empty file"):
        sio.read_pushes(str(empty))
    text = tmp_path / "text.csv"
    text.write_text("t,x,force\n0,a,1\n")
    with pytest.raises(ValueError, match="non-numeric"):
        sio.read_pushes(str(text))


def test_complexpendulum_reader_affine_force(rig, shared_data_dir):
    xml = sio.read_rig_params(os.path.join(shared_data_dir, "complexpendulum",
                                           "params.xml"))
    for tr, pwm in zip(rig, (0.06, 0.08, 0.10, 0.12), strict=True):
        np.testing.assert_allclose(tr.force, xml["M1"] * pwm + xml["M0"], rtol=1e-9)
        assert tr.theta is not None and np.all(np.diff(tr.t) > 0)


# ---------------------------------------------------------------------- real data


def test_real_pushes_plausible_and_self_consistent(rig):
    """The lab rig's pushes: plausible, both routes agree (margins stated here).

    Measured (all four files, defaults): the 0.45 N push creeps in stick-slip and is
    rejected (POOR_FIT, curve-fit RMS 1.8 % of its travel); from the other three:
    transfer function [M+m, F_c, k] = [0.493, 0.613, 0.427], curve fit
    [0.447, 0.569, 0.498], pole-corrected [0.515, 0.599, 0.448] / [0.455, 0.562,
    0.509]. params.xml (not ground truth) has cart + pole = 0.551 kg. The rig is not
    a first-order lag (its velocity keeps creeping up), so the two estimators weight
    that misfit differently: they agree within 12 % (M+m), 8 % (F_c), 17 % (k).
    """
    res = identify_friction([tr.push() for tr in rig])
    assert int(res.status) == status.OK
    assert res.push_status.tolist() == [status.POOR_FIT, 0, 0, 0]
    routes = res.routes()
    for r in routes.values():
        assert int(r.status) == status.OK
        m, fc, k = np.asarray(r.kp)
        assert 0.3 < m < 0.8  # kg: a ~0.5 kg cart and pole
        # F_c: the 0.67 N push slides freely, the 0.45 N one barely creeps
        assert 0.45 < fc < 0.671
        assert 0.2 < k < 1.0
        assert float(r.condition) < 20
    tf, cf = (np.asarray(routes[n].kp) for n in ("transfer_function", "curve_fit"))
    rel = np.abs(tf - cf) / cf
    assert np.all(rel < [0.15, 0.10, 0.20]), rel
    tfc, cfc = (np.asarray(routes[n].kp) for n in ("transfer_function_com",
                                                    "curve_fit_com"))
    assert np.all(np.abs(tfc - cfc) / cfc < [0.15, 0.10, 0.20])
    # the pole correction changes little on the rig (its pole barely swings)
    assert np.all(np.abs(cfc - cf) / cf < 0.05)
    # per-push fits: the accepted pushes follow Eq. (10) to < 0.5 % of their travel
    ok = np.asarray(res.push_status) == 0
    assert np.all(np.asarray(res.curve_fit.rms)[ok] / np.asarray(res.travel)[ok]
                  < 0.005)


# ---------------------------------------------------------------------------- CLI


def test_cli_on_real_data(rig, shared_data_dir, tmp_path, capsys):
    d = os.path.join(shared_data_dir, "complexpendulum")
    out = tmp_path / "est.json"
    rc = identify_cli([*(os.path.join(d, f) for f in FILES), "--json", str(out)])
    text = capsys.readouterr().out
    assert rc == 0
    assert "curve_fit_com" in text and "poor fit" in text and "estimate: M+m" in text
    est = json.loads(out.read_text())["friction"]
    np.testing.assert_allclose(
        [est["total_mass"], est["coulomb"], est["viscous"]],
        np.asarray(identify_friction([tr.push() for tr in rig]).kp), rtol=1e-9)


def test_cli_pushes_and_inertial_csv(tmp_path, capsys):
    pushes = ref.pushes([3.0, 4.5, 6.0])
    cols = [np.concatenate(c) for c in zip(*[
        (t, x, np.gradient(x, t), th, np.gradient(th, t), np.full(t.shape, f))
        for t, x, f, th in pushes], strict=True)]
    ids = np.concatenate([np.full(p[0].shape, i) for i, p in enumerate(pushes)])
    path = tmp_path / "pushes.csv"
    sio.write_trajectory(path, *cols, push=ids)
    assert identify_cli([str(path)]) == 0
    text = capsys.readouterr().out
    assert "from 3 push(es)" in text and "1.18" in text
    # a swing: the force varies, so auto mode runs the inertial identification
    t, s, f = ref.swing()
    swing = tmp_path / "swing.csv"
    sio.write_trajectory(swing, t, *s.T, f)
    assert identify_cli([str(swing), "--coulomb", "2.04", "--viscous", "4.26"]) == 0
    text = capsys.readouterr().out
    assert "estimate: xi = [M+m, ml, J+ml^2] = [1.18" in text and "; ok)" in text


def test_cli_errors(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("time,pos,force\n0,0,1\n")
    assert identify_cli([str(bad)]) == 2
    assert "missing column(s) ['t', 'x']" in capsys.readouterr().err
    assert identify_cli([str(tmp_path / "nope.csv")]) == 2
