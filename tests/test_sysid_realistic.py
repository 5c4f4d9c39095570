"""Identification on realistic logs (issue 17).

Simulated closed-loop rig logs (swing-up + balancing under the model-based controller,
the rig's affine drive with its offset, 100 Hz, encoder quantisation 5.7e-5 m /
0.0015 rad, angle wrapped to (-pi, pi]) and the real free swings of the
complexpendulum rig (FreeFall.csv: cart free; FreeFallHold.csv: cart held).
"""

import json
import os
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpole.dynamics import wrap_angle
from jaxpole.params import CartPoleParams, xi
from jaxpole.sysid import (
    closed_loop_log,
    identify_free_swing,
    identify_inertial,
    pipeline,
    status,
)
from jaxpole.sysid import io as sio
from tests._sysid import identify_cli

PLANT = CartPoleParams()  # the paper's nominal rig: M+m = 1.18, F_c 2.04, k 4.26
SEEDS = (0, 1, 2)
N = 1500  # 15 s: swing-up (about 7 s at the default f_max) + 8 s of balancing


@pytest.fixture(scope="module")
def logs():
    with jax.enable_x64(True):
        return [jax.tree_util.tree_map(np.asarray,
                                       closed_loop_log(PLANT, jax.random.PRNGKey(s),
                                                       n_samples=N))
                for s in SEEDS]


def _identify(t, x, theta, force):
    # the CLI's defaults: velocities differentiated, informative rows only
    return identify_inertial(t, x, x, theta, theta, force, coulomb=2.04,
                             viscous=4.26, differentiate=True)


def test_log_is_swing_up_then_balancing_with_the_rig_drive(logs):
    for log in logs:
        up = np.abs(np.asarray(wrap_angle(log.states[:, 2]))) < 0.2
        assert up[-300:].all() and not up[:100].any()
        assert np.all(np.abs(log.theta) <= np.pi)
        assert np.sum(np.abs(np.diff(log.theta)) > np.pi) >= 1  # wraps in the log
        on = log.pwm != 0
        np.testing.assert_allclose(log.force[on], 11.1666666666 * log.pwm[on]
                                   - 0.22222222, rtol=1e-9)
        assert np.all(log.force[~on] == 0)


@pytest.mark.parametrize("x64", [False, True], ids=["float32", "float64"])
def test_closed_loop_logs_within_5_percent_default_options(logs, x64):
    """Measured (float64): max |error| over xi and seeds 1.1 %; the balancing part is
    left out (13 % of the 60 s log used, 50 % of these 15 s logs)."""
    truth = np.asarray(xi(PLANT))
    with jax.enable_x64(x64):
        for log in logs:
            res = _identify(log.t, log.x, log.theta, log.force)
            assert int(res.status) == status.OK, status.status_message(res.status)
            np.testing.assert_allclose(np.asarray(res.xi), truth, rtol=0.05)
            assert np.all(np.asarray(res.equation_residual) < 0.05)
            assert int(res.n_rows) < 2 * N * 0.8  # balancing rows left out


def test_rewrapped_log_gives_the_same_answer_and_float32_matches_float64(logs):
    log = logs[0]
    unwrapped = sio.unwrap_angle(log.theta)
    shifted = np.remainder(log.theta, 2 * np.pi)  # wrapped to [0, 2 pi) instead
    with jax.enable_x64(True):
        ref = np.asarray(_identify(log.t, log.x, log.theta, log.force).xi)
        for theta in (unwrapped, shifted, unwrapped + 4 * np.pi):
            got = np.asarray(_identify(log.t, log.x, theta, log.force).xi)
            np.testing.assert_allclose(got, ref, rtol=1e-9)
    got32 = np.asarray(_identify(log.t, log.x, log.theta, log.force).xi)
    np.testing.assert_allclose(got32, ref, rtol=1e-3)  # measured 1e-6


def test_all_rows_with_quantisation_noise_are_worse_and_flagged(logs):
    """Without the excitation selection the quasi-static balancing rows raise the
    cart equation's residual: measured 0.035 against 0.020 on this 15 s log, 0.12
    against 0.019 on a 60 s log (POOR_FIT there)."""
    log = logs[0]
    with jax.enable_x64(True):
        sel = _identify(log.t, log.x, log.theta, log.force)
        full = identify_inertial(log.t, log.x, log.x, log.theta, log.theta, log.force,
                                 coulomb=2.04, viscous=4.26, differentiate=True,
                                 min_excitation=None)
    assert int(full.n_rows) > int(sel.n_rows)
    assert float(full.equation_residual[0]) > 1.5 * float(sel.equation_residual[0])


def _trajectory(log):
    return sio.Trajectory(t=log.t, x=log.x, force=log.force, theta=log.theta,
                          source="log.csv")


def test_a_short_barely_excited_window_is_not_ok(logs):
    """Issue 32: 0.3 s of the swing-up, every row (no excitation selection). The
    relative standard error of xi (status.relative_std_error) tells: measured
    (float64, seeds 0-2) ml 15-21 % for psvf (ml 21-34 % low), 11-31 % for
    derivative_ls (17-34 % low; it used to report ok), against 0.26-0.28 % on
    the full logs (xi within 1.1 %). A window where psvf passes every other
    check (seed 2, 0.5-0.8 s: ml 22 % low, 12 % standard error) is UNCERTAIN."""
    truth = np.asarray(xi(PLANT))
    short = pipeline.IdentifyOptions(coulomb=2.04, viscous=4.26, start=0.0, end=0.3,
                                     min_excitation=0.0)
    with jax.enable_x64(True):
        for log in logs:
            rep = pipeline.identify_log(_trajectory(log), short)
            assert rep.status != status.OK and rep.estimate is None
            dls = rep.routes["derivative_ls"]
            assert dls.status == status.UNCERTAIN and max(dls.relative_std) > 0.05
            assert "relative standard error" in pipeline.route_reason(dls, short)
            assert abs(dls.xi[1] / truth[1] - 1) > 0.1  # why it must not be ok
        tr = _trajectory(logs[2])
        opts = short.__class__(**{**short.__dict__, "start": 0.5, "end": 0.8})
        rep = pipeline.identify_log(tr, opts)
        psvf = rep.routes["psvf"]
        assert psvf.status == status.UNCERTAIN and rep.status == status.UNCERTAIN
        assert psvf.relative_std[1] > 0.05 and abs(psvf.xi[1] / truth[1] - 1) > 0.1
        assert "relative standard error" in rep.reason
        # the library call on the same samples says the same
        w = tr.window(0.5, 0.8)
        lib = identify_inertial(w.t, w.x, w.x, w.theta, w.theta, w.force,
                                coulomb=2.04, viscous=4.26, differentiate=True,
                                min_excitation=None)
        assert int(lib.status) == status.UNCERTAIN
        np.testing.assert_allclose(np.asarray(lib.relative_std), psvf.relative_std,
                                   rtol=1e-9)
        full = pipeline.identify_log(tr, pipeline.IdentifyOptions(coulomb=2.04,
                                                                  viscous=4.26))
        assert full.status == status.OK
        assert max(full.routes["psvf"].relative_std) < 0.01


def test_cli_on_a_rig_format_log_and_its_rewrapped_copy(logs, tmp_path, capsys,
                                                       shared_data_dir):
    log = logs[1]
    xml = os.path.join(shared_data_dir, "complexpendulum", "params.xml")
    shutil.copy(xml, tmp_path / "params.xml")
    out = {}
    for name, theta in (("log", log.theta), ("rewrapped",
                                              np.remainder(log.theta, 2 * np.pi))):
        path = tmp_path / f"{name}.csv"
        sio.write_complexpendulum(str(path), log.t, log.pwm, log.x, theta)
        js = tmp_path / f"{name}.json"
        assert identify_cli([str(path), "--coulomb", "2.04", "--viscous", "4.26",
                     "--json", str(js)]) == 0
        text = capsys.readouterr().out
        assert "used " in text and "res pole" in text and "route psvf; ok" in text
        out[name] = json.loads(js.read_text())["inertial"][0]
    np.testing.assert_allclose(out["log"]["xi"], np.asarray(xi(PLANT)), rtol=0.05)
    np.testing.assert_allclose(out["rewrapped"]["xi"], out["log"]["xi"], rtol=1e-9)
    assert out["log"]["routes"]["derivative_ls"]["status"] in (status.OK,
                                                               status.POOR_FIT)


@pytest.mark.slow
def test_cli_validate_refines_by_gradient_and_plots(logs, tmp_path, capsys,
                                                    shared_data_dir):
    log = logs[2]
    shutil.copy(os.path.join(shared_data_dir, "complexpendulum", "params.xml"),
                tmp_path / "params.xml")
    path = tmp_path / "log.csv"
    sio.write_complexpendulum(str(path), log.t, log.pwm, log.x, log.theta)
    rc = identify_cli([str(path), "--coulomb", "2.04", "--viscous", "4.26",
                       "--validate", "--out", str(tmp_path / "out")])
    assert rc == 0
    est = json.loads((tmp_path / "out" / "estimates.json").read_text())["inertial"][0]
    val = est["validation"]
    assert set(val) >= {"psvf", "gradient"}
    for route in val.values():
        assert route["0.5s"]["theta_rms"] < 0.2 * route["0.5s"]["hold_theta_rms"]
    np.testing.assert_allclose(est["xi"], np.asarray(xi(PLANT)), rtol=0.05)
    assert os.path.getsize(est["plot"]) > 10000


# ------------------------------------------------------------- free swings


@jax.jit
def _free_rollout(plant, state0):
    from jaxpole.controllers.base import make_constant
    from jaxpole.simulate import simulate

    return simulate(plant, make_constant(0.0), state0, jax.random.PRNGKey(0),
                    n_steps=800).states


def _free_swing(held, x64):
    """A jaxpole free swing (F = 0) from near upright, cart free or held."""
    plant = PLANT.replace(coulomb_friction=1e3 if held else 0.3,
                          viscous_friction=0.0 if held else 0.5)
    with jax.enable_x64(x64):
        plant = jax.tree_util.tree_map(lambda v: jnp.asarray(v, float), plant)
        s = np.asarray(_free_rollout(plant, jnp.array([0.0, 0.0, 0.3, 0.0])))
    t = 0.01 * np.arange(s.shape[0])
    return t, s[:, 0], np.asarray(wrap_angle(s[:, 2])), plant


@pytest.mark.parametrize("x64", [False, True], ids=["float32", "float64"])
@pytest.mark.parametrize("held", [True, False], ids=["held", "free"])
def test_free_swing_recovers_the_ratios(held, x64):
    t, x, theta, plant = _free_swing(held, x64)
    M, m, l, J = (float(v) for v in (plant.cart_mass, plant.pole_mass,
                                     plant.pole_com, plant.pole_inertia))
    with jax.enable_x64(x64):
        res = identify_free_swing(t, x, theta)
    assert int(res.pole_status) == status.OK
    np.testing.assert_allclose(float(res.length), (J + m * l**2) / (m * l),
                               rtol=2e-3)
    assert abs(float(res.damping)) < 2e-3  # the simulator's pivot is frictionless
    if held:
        assert int(res.cart_status) == status.NOT_AVAILABLE
        assert np.isnan(float(res.ratio))
    else:
        assert int(res.cart_status) == status.OK
        np.testing.assert_allclose(float(res.ratio), m * l / (M + m), rtol=0.02)
        np.testing.assert_allclose(np.asarray(res.cart_friction),
                                   [0.3 / (M + m), 0.5 / (M + m)], rtol=0.1)


@pytest.fixture(scope="module")
def free_logs(shared_data_dir):
    d = os.path.join(shared_data_dir, "complexpendulum")
    return {n: sio.read_complexpendulum(os.path.join(d, n))
            for n in ("FreeFall.csv", "FreeFallHold.csv")}


def test_real_free_swings_consistent_and_physical(free_logs, shared_data_dir):
    """Measured (float64): L = (J+ml^2)/ml = 0.3550 m (FreeFall) and 0.3558 m
    (FreeFallHold), 0.23 % apart; params.xml (the rig project's own model, not
    ground truth) has J/(m_p l) = 0.3569 m (its J is about the pivot). Pivot damping
    d/ml = 0.024 / 0.020 m/s. FreeFall's cart equation gives ml/(M+m) = 0.0301 m
    (params.xml: 0.0299) but fits poorly (relative residual 0.17: the cart sticks
    and slips), so it is POOR_FIT, not an estimate."""
    with jax.enable_x64(True):
        res = {n: identify_free_swing(tr.t, tr.x, tr.theta)
               for n, tr in free_logs.items()}
    free, held = res["FreeFall.csv"], res["FreeFallHold.csv"]
    for r in res.values():
        assert int(r.pole_status) == status.OK
        assert float(r.pole_residual) < 0.05
        assert 0.30 < float(r.length) < 0.40  # m: a ~0.5 m pole's pendulum length
        assert 0 < float(r.damping) < 0.05
    assert abs(float(free.length) / float(held.length) - 1) < 0.005
    assert abs(float(free.damping) / float(held.damping) - 1) < 0.3
    rig = sio.read_rig_params(os.path.join(shared_data_dir, "complexpendulum",
                                           "params.xml"))
    assert abs(float(held.length) / (rig["J"] / (rig["mp"] * rig["l"])) - 1) < 0.01
    assert int(held.cart_status) == status.NOT_AVAILABLE
    assert int(free.cart_status) == status.POOR_FIT
    # the same logs re-wrapped to [0, 2 pi): the same answer
    tr = free_logs["FreeFallHold.csv"]
    with jax.enable_x64(True):
        again = identify_free_swing(tr.t, tr.x, np.remainder(tr.theta, 2 * np.pi))
    np.testing.assert_allclose(float(again.length), float(held.length), rtol=1e-9)


def test_cli_free_swing_validates_and_plots(free_logs, tmp_path, capsys):
    """Measured: open-loop theta error at 0.2 / 0.5 / 1 s, FreeFallHold 0.008 /
    0.027 / 0.11 rad against 0.76 / 1.58 / 1.57 rad for the hold predictor."""
    path = free_logs["FreeFallHold.csv"].source
    rc = identify_cli([path, "--validate", "--out", str(tmp_path), "--gradient-iters",
                       "20"])
    text = capsys.readouterr().out
    assert rc == 0
    assert "L = (J+ml^2)/ml = 0.35" in text and "Not identifiable: M+m" in text
    assert "0.0000" not in text.split("free swing (no drive")[1].split("L =")[0]
    est = json.loads((tmp_path / "estimates.json").read_text())["free"][0]
    v = est["validation"]
    for h in ("0.2s", "0.5s", "1s"):
        assert v[h]["theta_rms"] < 0.2 * v[h]["hold_theta_rms"]
    # the gradient route is reported either way: validated beside the others when
    # it improved on its start (200 iterations, the default: L = 0.3557 m), or as
    # FAILED with that reason (possible in these 20 iterations)
    routes = est["validation_routes"]
    assert {"psvf", "derivative_ls"} <= set(routes) and "route gradient" in text
    if "gradient" in routes:
        assert (routes["gradient"]["1s"]["theta_rms"]
                <= 1.05 * routes["psvf"]["1s"]["theta_rms"])
    else:
        assert "route gradient: FAILED: did not improve on its start" in text
    assert abs(est["derivative_ls"]["length"] / est["length"] - 1) < 0.01
    assert os.path.getsize(est["plot"]) > 10000


def test_cli_window_options_and_an_empty_window(logs, tmp_path, capsys,
                                                shared_data_dir):
    log = logs[0]
    shutil.copy(os.path.join(shared_data_dir, "complexpendulum", "params.xml"),
                tmp_path / "params.xml")
    path = str(tmp_path / "log.csv")
    sio.write_complexpendulum(path, log.t, log.pwm, log.x, log.theta)
    base = [path, "--coulomb", "2.04", "--viscous", "4.26"]
    js = tmp_path / "w.json"
    assert identify_cli([*base, "--window", "0:7.5", "--json", str(js)]) == 0
    rec = json.loads(js.read_text())["inertial"][0]
    assert rec["window"] == [0.0, 7.5] and rec["samples"] == 751
    np.testing.assert_allclose(rec["xi"], np.asarray(xi(PLANT)), rtol=0.05)
    # as long a window (751 samples: the same compiled program), given by its ends
    assert identify_cli([*base, "--start", "0.5", "--end", "8", "--json", str(js)]) == 0
    assert json.loads(js.read_text())["inertial"][0]["window"] == [0.5, 8.0]
    capsys.readouterr()
    assert identify_cli([*base, "--window", "100:200"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds 0 sample(s)" in err
    # the balancing part alone: nothing informative, said so, no estimate
    assert identify_cli([*base, "--window", "10:15"]) == 1
    out = capsys.readouterr().out
    assert "FAILED: cannot identify" in out and "estimate:" not in out
    # 0.3 s, every row: no route is ok (issue 32), the standard error is printed
    assert identify_cli([*base, "--window", "0:0.3", "--min-excitation", "0"]) == 1
    out = capsys.readouterr().out
    assert "uncertain estimate" in out and "estimate: xi" not in out
