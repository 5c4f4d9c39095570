"""The MPC controller (jaxpole.controllers.mpc): its plan against the LQR law it must
reproduce near upright, its solver, its invariances, its errors, a closed-loop
swing-up, and the sample period behind the EKF."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from jaxpole.controller import Controller
from jaxpole.controllers import make_filtered, make_mpc
from jaxpole.controllers.lqr import linearize, lqr_gain
from jaxpole.controllers.mpc import (
    MPCState,
    plan_cost,
    select_cost,
    solve,
    valid_data,
)
from jaxpole.evaluate import evaluate
from jaxpole.params import CartPoleParams, nominal, sample_params
from jaxpole.params import xi as xi_of
from jaxpole.plant import lab_sensing, paper_sensor_noise
from jaxpole.simulate import simulate

H = 0.02
FRICTIONLESS = CartPoleParams(coulomb_friction=0.0, viscous_friction=0.0)
# near-LQ problem: no energy or rail terms, a bound far away
LQ = dict(q=(20.0, 5.0, 100.0, 50.0), energy_weight=0.0, energy_rate=0.0,
          rail_weight=0.0, force_limit=1e3, init_amplitude=0.0, adapt=False)


def _zoh(xi, h, gravity):
    """Zero-order-hold discretisation of Eq. (34) by SciPy's expm."""
    a, b = (np.asarray(m, float) for m in linearize(np.asarray(xi), gravity))
    blk = np.zeros((5, 5))
    blk[:4, :4], blk[:4, 4:] = a, b
    e = scipy.linalg.expm(blk * h)
    return e[:4, :4], e[:4, 4]


def _dlqr(xi, q, r, h, gravity):
    """Discrete LQR gain of the ZOH model with stage cost ``h (x^T Q x + r u^2)``:
    SciPy's DARE (independent of jaxpole's integrator and Riccati solver)."""
    ad, bd = _zoh(xi, h, gravity)
    bd = bd.reshape(4, 1)
    qd, rd = np.diag(q) * h, np.array([[r * h]])
    p = scipy.linalg.solve_discrete_are(ad, bd, qd, rd)
    return np.linalg.solve(rd + bd.T @ p @ bd, bd.T @ p @ ad).reshape(4)


HORIZON_LQ = 100


def test_first_action_is_the_lqr_law_near_upright():
    """Near upright, no bound, rail or energy term, a 2 s horizon: iLQR started
    from the plan of the *continuous-time* LQR law (python-control) converges to the
    discrete-time LQR law (SciPy's DARE on the ZOH model), which it must
    reproduce."""
    q = np.array([20.0, 5.0, 100.0, 50.0])
    xi = np.asarray(xi_of(FRICTIONLESS))
    k_d = _dlqr(xi, q, 1.0, H, 9.81)
    k_c = lqr_gain(xi, np.diag(q), 1.0, 9.81)  # python-control, continuous time
    ad, bd = _zoh(xi, H, 9.81)
    c = make_mpc(FRICTIONLESS, horizon=HORIZON_LQ, **LQ)
    run = jax.jit(lambda d, s, p: solve(d, s, p, horizon=HORIZON_LQ, iterations=3,
                                        plan_dt=H))
    for s in ([0.01, 0.0, 0.004, 0.0], [-0.005, 0.02, -0.003, 0.01],
              [0.0, 0.0, 0.002, -0.02]):
        s = np.asarray(s)
        x, warm = s.copy(), []
        for _ in range(HORIZON_LQ):  # the continuous law's plan on the ZOH model
            warm.append(-k_c @ x)
            x = ad @ x + bd * warm[-1]
        plan, _ = run(c.data, jnp.asarray(s), jnp.asarray(warm))
        np.testing.assert_allclose(float(plan[0]), -k_d @ s, rtol=3e-3,
                                   atol=3e-4 * np.abs(k_d) @ np.abs(s))
        # the two laws differ by more than the tolerance: the plan moved
        assert abs(-k_c @ s + k_d @ s) > 0.01 * abs(k_d @ s)


def test_near_upright_a_sample_plans_on_the_balance_cost():
    """The default swing-up weights and energy terms, the paper's LQR weights as the
    balance cost: within ``balance_angle`` the controller's command (warm-started as
    in the test above) is the discrete LQR law of those weights (SciPy's DARE), with
    ``balance_angle = 0`` it is not."""
    q_bal = np.array([20.0, 5.0, 100.0, 50.0])
    xi = np.asarray(xi_of(FRICTIONLESS))
    k_d = _dlqr(xi, q_bal, 1.0, H, 9.81)
    k_c = lqr_gain(xi, np.diag(q_bal), 1.0, 9.81)
    ad, bd = _zoh(xi, H, 9.81)
    kw = dict(horizon=HORIZON_LQ, balance_q=q_bal, rail_weight=0.0, force_limit=1e3,
              init_amplitude=0.0, adapt=False)
    on = make_mpc(FRICTIONLESS, balance_angle=0.2, **kw)
    off = make_mpc(FRICTIONLESS, balance_angle=0.0, **kw)
    act = jax.jit(chex.assert_max_traces(
        lambda c, st, obs: c.act(st, obs, jax.random.PRNGKey(0)), n=1))
    st0 = on.init(jax.random.PRNGKey(0))
    for s in ([0.01, 0.0, 0.004, 0.0], [-0.005, 0.02, -0.003, 0.01]):
        x, warm = np.asarray(s), []
        for _ in range(HORIZON_LQ):
            warm.append(-k_c @ x)
            x = ad @ x + bd * warm[-1]
        st = st0.replace(plan=jnp.asarray(warm, st0.plan.dtype))
        s = jnp.asarray(s)
        f_on, _ = act(on, st, s)
        f_off, _ = act(off, st, s)
        np.testing.assert_allclose(float(f_on), -k_d @ s, rtol=3e-3,
                                   atol=3e-4 * np.abs(k_d) @ np.abs(s))
        assert abs(float(f_off) + float(k_d @ s)) > 0.05 * abs(float(k_d @ s))


def test_select_cost_reads_the_wrapped_angle_of_the_sample():
    d = make_mpc(balance_angle=0.2).data
    for theta, near in ((0.1, True), (2 * np.pi - 0.1, True), (-0.19, True),
                        (0.25, False), (np.pi, False)):
        c = select_cost(d, jnp.array([0.0, 0.0, theta, 0.0]))
        q, p = (d.balance_q, d.balance_terminal) if near else (d.q, d.terminal)
        np.testing.assert_array_equal(c.q, q)
        np.testing.assert_array_equal(c.terminal, p)
        assert (float(c.energy_weight) == 0.0) == near
        assert (float(c.energy_rate) == 0.0) == near
        np.testing.assert_array_equal(c.rail_weight, d.rail_weight)


# one compiled act and one compiled solve for every controller of these settings
# (weights and models are data): the tests below share them
SMALL = dict(horizon=20, iterations=2)
# (traced once: every call in this file has one structure and one set of shapes)
_act = jax.jit(chex.assert_max_traces(lambda c, st, obs, key: c.act(st, obs, key),
                                      n=1))
_solve_small = jax.jit(lambda d, s, p: solve(d, s, p, plan_dt=H, **SMALL))


def test_cost_decreases_each_iteration():
    c = make_mpc(**SMALL)
    s0 = jnp.array([0.0, 0.0, np.pi, 0.0])
    plan = c.init(jax.random.PRNGKey(0)).plan
    new, costs = _solve_small(c.data, s0, plan)
    costs = np.asarray(costs)
    assert np.all(np.diff(costs) <= 1e-6 * costs[0])
    assert costs[-1] < 0.9 * costs[0]
    # the reported costs are those of the plans (independent re-evaluation)
    cost = jax.jit(lambda d, s, p: plan_cost(d, s, p, horizon=SMALL["horizon"],
                                             plan_dt=H))
    np.testing.assert_allclose(float(cost(c.data, s0, new)), costs[-1], rtol=1e-4)
    np.testing.assert_allclose(float(cost(c.data, s0, plan)), costs[0], rtol=1e-4)


def test_gradient_method_decreases_the_cost_too():
    c = make_mpc(horizon=30)
    plan = c.init(jax.random.PRNGKey(0)).plan
    _, costs = jax.jit(lambda d, s, p: solve(d, s, p, horizon=30, iterations=3,
                                             plan_dt=H, method="gradient"))(
        c.data, jnp.array([0.0, 0.0, np.pi, 0.0]), plan)
    costs = np.asarray(costs)
    assert np.all(np.diff(costs) <= 1e-6 * costs[0]) and costs[-1] < costs[0]


@pytest.fixture(scope="module")
def small():
    return make_mpc(**SMALL)


def test_jit_equals_eager():
    tiny = make_mpc(horizon=3, iterations=1)
    st = tiny.init(jax.random.PRNGKey(0))
    obs = jnp.array([0.02, -0.1, 2.5, 1.0])
    f_e, st_e = tiny.act(st, obs, jax.random.PRNGKey(1))
    f_j, st_j = jax.jit(tiny.act)(st, obs, jax.random.PRNGKey(1))
    np.testing.assert_allclose(float(f_j), float(f_e), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(st_j.plan, st_e.plan, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(st_j.pole_stats, st_e.pole_stats, rtol=1e-5)


def test_warm_start_is_the_shifted_plan(small):
    st = small.init(jax.random.PRNGKey(0))
    obs = jnp.array([0.02, -0.1, 2.5, 1.0])
    f, st1 = _act(small, st, obs, jax.random.PRNGKey(1))
    # the plan's first force is the command, the rest is the warm start
    plan, _ = _solve_small(small.data, obs, st.plan)
    np.testing.assert_allclose(float(f), float(plan[0]), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(st1.plan[:-1], plan[1:], rtol=1e-5, atol=1e-5)
    assert float(st1.plan[-1]) == float(plan[-1])


def test_vmap_over_models_and_states_equals_a_loop(small):
    plants = sample_params(jax.random.PRNGKey(3), n=3)
    batch = jax.vmap(lambda p: make_mpc(p, **SMALL))(plants)
    obs = jnp.array([[0.0, 0.0, np.pi, 0.0], [0.05, 0.3, 2.0, -2.0],
                     [-0.02, 0.0, 0.1, 0.5]])
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    st = jax.vmap(lambda c, k: c.init(k))(batch, keys)
    f_v, _ = jax.jit(jax.vmap(lambda c, s, o, k: c.act(s, o, k)))(batch, st, obs, keys)
    for i in range(3):
        p = jax.tree_util.tree_map(lambda v, i=i: v[i], plants)
        c = make_mpc(p, **SMALL)
        f, _ = _act(c, c.init(keys[i]), obs[i], keys[i])
        np.testing.assert_allclose(float(f_v[i]), float(f), rtol=1e-3, atol=1e-3)


def test_new_weights_and_models_do_not_recompile(small):
    obs = jnp.array([0.0, 0.0, np.pi, 0.0])
    key = jax.random.PRNGKey(0)
    plans = []
    for kw in (dict(), dict(q=(10.0, 1.0, 5.0, 1.0), r=2.0, energy_weight=50.0),
               dict(model=CartPoleParams(pole_com=0.25), rail_margin=0.08,
                    smoothing=0.1),
               dict(balance_q=(10.0, 1.0, 50.0, 5.0), balance_angle=3.2)):
        c = make_mpc(**SMALL, **kw)
        plans.append(np.asarray(_act(c, c.init(key), obs, key)[1].plan))
    # (_act asserts that it is traced once)
    # the new data were used: four different plans from one compilation (the last
    # plans the hanging pole on the balance cost: balance_angle > pi)
    assert not any(np.allclose(plans[0], p) for p in plans[1:])


@pytest.mark.parametrize("kwargs, match", [
    (dict(horizon=0), "horizon"),
    (dict(horizon=2.5), "horizon"),
    (dict(iterations=0), "iterations"),
    (dict(method="newton"), "method"),
    (dict(q=(1.0, np.nan, 1.0, 1.0)), "q"),
    (dict(q=(1.0, -1.0, 1.0, 1.0)), "q"),
    (dict(r=0.0), "r"),
    (dict(r=np.inf), "r"),
    (dict(energy_weight=np.nan), "energy_weight"),
    (dict(rail_weight=-1.0), "rail_weight"),
    (dict(rail_margin=0.3), "rail_margin"),
    (dict(smoothing=0.0), "smoothing"),
    (dict(terminal=np.full((4, 4), np.nan)), "terminal"),
    (dict(balance_q=(1.0, 1.0, -1.0, 1.0)), "balance_q"),
    (dict(balance_terminal=np.full((4, 4), np.inf)), "balance_terminal"),
    (dict(balance_angle=np.nan), "balance_angle"),
    (dict(period=0.02, plan_dt=0.015), "plan_dt"),
    (dict(period=-0.02), "period"),
    (dict(model=("cart_mass", -1.0)), "model"),
    (dict(model=("pole_com", np.nan)), "model"),
])
def test_bad_input_is_one_clear_error(kwargs, match):
    if "model" in kwargs:  # an unphysical plant, built past CartPoleParams' checks
        name, value = kwargs["model"]
        good = CartPoleParams()
        leaves, tree = jax.tree_util.tree_flatten(good)
        fields = list(good.asdict())
        leaves[fields.index(name)] = value
        kwargs = dict(model=jax.tree_util.tree_unflatten(tree, leaves))
    with pytest.raises(ValueError, match=match):
        make_mpc(**kwargs)


def test_period_not_a_multiple_of_dt_is_refused_before_work(small):
    plants = sample_params(jax.random.PRNGKey(0), n=2)
    with pytest.raises(ValueError, match="not a whole multiple"):
        evaluate(small, plants, jax.random.PRNGKey(0), dt=0.008)


def test_invalid_data_under_jit_command_nan(small):
    bad = small.replace(data=small.data.replace(r=jnp.asarray(-1.0, float)))
    assert not bool(valid_data(bad.data)) and bool(valid_data(small.data))
    st = small.init(jax.random.PRNGKey(0))
    f, _ = _act(bad, st, jnp.zeros(4), jax.random.PRNGKey(0))
    assert np.isnan(float(f))
    f_ok, _ = _act(small, st, jnp.zeros(4), jax.random.PRNGKey(0))
    assert np.isfinite(float(f_ok))


def test_closed_loop_swing_up_of_the_nominal_plant():
    """From hanging, with lab sensing, the nominal model on Table-3 plants (exact
    stick-slip friction in the plant, the smooth law in the plan, the pole's length
    estimated online): upright within 5 s, held over the last 5 s of 20 s, on the
    rail throughout (`jaxpole.evaluate`'s success)."""
    c = make_mpc(nominal())
    plants = jax.tree_util.tree_map(
        lambda v: v[:3], sample_params(jax.random.PRNGKey(123), n=16))
    m = evaluate(c, plants, jax.random.PRNGKey(0), duration=20.0, dt=H,
                 realism=lab_sensing())
    assert np.all(np.asarray(m.success)), np.asarray(m.failure)
    assert np.all(np.asarray(m.time_to_upright) < 5.0)


def test_inner_controller_acts_at_its_own_period_behind_the_filter_under_vmap():
    """The rollout and the filter call an inner controller only at its period, also
    under vmap (their lax.cond has an unbatched predicate, so it stays a cond):
    counted by a host callback inside the inner act."""
    calls = []

    def act(data, st, obs, key):
        jax.debug.callback(lambda v: calls.append(1), obs[0])
        return data * obs[0], st

    inner = Controller(data=jnp.asarray(0.0), init_fn=lambda d, k: (), act_fn=act,
                       period=0.02)
    plants = sample_params(jax.random.PRNGKey(0), n=4)
    for ctrl, dt in ((inner, 0.01), (make_filtered(inner, nominal(),
                                                    paper_sensor_noise()), 0.005)):
        calls.clear()
        jax.block_until_ready(evaluate(ctrl, plants, jax.random.PRNGKey(1),
                                       duration=5.0, dt=dt,
                                       realism=paper_sensor_noise()))
        assert len(calls) == 4 * round(5.0 / 0.02)


def test_mpc_behind_the_filter_and_in_simulate_plans_on_the_estimate(small):
    """`make_filtered` wraps the MPC like any controller: its first command is the
    MPC's own from the first measurement (the filter starts at it)."""
    filt = make_filtered(small, nominal(), paper_sensor_noise())
    s0 = jnp.array([0.0, 0.0, np.pi, 0.0])
    r = jax.jit(lambda k: simulate(nominal(), filt, s0, k, n_steps=4, dt=0.01,
                                   realism=paper_sensor_noise()))(
        jax.random.PRNGKey(0))
    f0, _ = _act(small, small.init(jax.random.PRNGKey(0)), r.observations[0],
                 jax.random.PRNGKey(0))
    np.testing.assert_allclose(float(r.commanded[0]), float(f0), rtol=1e-3,
                               atol=1e-3)
    assert float(r.commanded[1]) == float(r.commanded[0])  # held for one period
    assert isinstance(small.init(jax.random.PRNGKey(0)), MPCState)


def test_pole_estimate_recovers_the_plants_pole_length():
    """`pole_regression` on a trajectory of a plant whose pole is 1.15 times the
    model's (NumPy loop over the library's RK4 step, forces given): the estimated
    scale is the plant's."""
    from jaxpole.controllers.mpc import pole_regression, pole_scale
    from jaxpole.integrate import step

    model = CartPoleParams()
    plant = CartPoleParams(pole_com=0.22 * 1.15,
                           pole_inertia=model.pole_inertia * 1.15**2)
    s = jnp.array([0.0, 0.0, 2.0, 0.0])
    stats = np.zeros(2)
    forces = 3.0 * np.sin(np.arange(100) * 0.3)
    plant_step = jax.jit(lambda s, u: step(plant, s, u, H, substeps=20,
                                           friction="smooth"))
    regression = jax.jit(lambda a, b: pole_regression(model, a, b, H))
    for u in forces:
        new = plant_step(s, jnp.float32(u))
        stats += np.asarray(regression(s, new))
        s = new
    assert abs(float(pole_scale(model, jnp.asarray(stats))) - 1.15) < 0.02


@pytest.mark.parametrize("extra, option", [
    (["--policy", "builtin:shipped"], "--policy"),
    (["--build", "exact"], "--build"),
    (["--f-max", "2"], "--f-max"),
])
def test_cli_controller_mpc_refuses_the_other_controllers_options(capsys, extra,
                                                                  option):
    from jaxpole.cli import main

    rc = main(["evaluate", "--controller", "mpc", "--n", "2", *extra])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1, err
    assert lines[0].startswith("jaxpole evaluate: error: ") and option in lines[0]
    assert "--controller mpc" in lines[0] and "compiling" not in err
