"""The library's public entry points answer invalid input with one clear line
(concrete) or a flag (traced), with one set of validity rules (`jaxpole.params`):
simulate, simulate_batch, step, evaluate; shapes, dtypes and keys checked at the
entry; ``jaxpole study --data-dir`` checks every file before any work."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpole.controllers import model_based_from_params
from jaxpole.controllers.base import make_constant, make_linear_feedback
from jaxpole.evaluate import evaluate
from jaxpole.integrate import step
from jaxpole.params import CartPoleParams, ParamRanges, is_valid, sample_params
from jaxpole.simulate import simulate, simulate_batch

KEY = jax.random.PRNGKey(0)
S0 = jnp.array([0.01, 0.0, 0.1, 0.0])
K_NOMINAL = jnp.array([-4.4721, -6.3036, -49.6229, -10.8670])
LQR = make_linear_feedback(K_NOMINAL)
N = 20
# (field, value) pairs outside the physical set, the cases among them
INVALID = [("cart_mass", -1.0), ("cart_mass", 0.0), ("gravity", -9.81),
           ("force_limit", -6.0), ("pole_mass", np.nan), ("viscous_friction", -0.5),
           ("rail_half_length", np.inf)]


def _raw(**fields):
    """A plant that skips construction-time validation (as tree_unflatten does)."""
    p = CartPoleParams()
    return CartPoleParams.tree_unflatten(
        None, [fields.get(n, getattr(p, n)) for n in p.asdict()])


@pytest.fixture(scope="module")
def run_jit():
    """simulate under jit with the plant's nine fields traced; one trace for all."""

    @jax.jit
    @chex.assert_max_traces(n=1)
    def run(leaves):
        return simulate(CartPoleParams.tree_unflatten(None, leaves), LQR, S0, KEY,
                        n_steps=N)

    chex.clear_trace_counter()
    return run


def _leaves(p):
    return [jnp.asarray(v, jnp.float32) for v in jax.tree_util.tree_leaves(p)]


# ------------------------------------------------------------------ validity rules


@pytest.mark.parametrize("field,value", INVALID)
def test_invalid_plant_under_jit_is_flagged_not_a_finite_answer(run_jit, field, value):
    r = run_jit(_leaves(_raw(**{field: value})))
    assert bool(r.invalid) and not bool(is_valid(_raw(**{field: value})))
    assert np.isnan(np.asarray(r.states)).all()  # no trajectory for no plant
    assert np.isnan(np.asarray(r.forces)).all()
    assert np.asarray(r.nonfinite).all() and bool(r.any_nonfinite)


def test_valid_plant_under_jit_equals_eager_and_is_not_flagged(run_jit):
    p = CartPoleParams(cart_mass=1.2, gravity=9.7)
    r = run_jit(_leaves(p))
    want = simulate(p, LQR, S0, KEY, n_steps=N)  # the concrete (checked) path
    assert not bool(r.invalid) and not bool(want.invalid)
    np.testing.assert_allclose(r.states, want.states, rtol=1e-6, atol=1e-7)
    assert not np.asarray(r.nonfinite).any()


@pytest.mark.parametrize("field,value", INVALID)
def test_concrete_invalid_plant_is_refused_by_every_entry_point(field, value):
    bad = _raw(**{field: value})
    batch = bad.broadcast((2,))
    allowed = "> 0" if field != "viscous_friction" else ">= 0"
    line = rf"CartPoleParams.{field} = {value!r}.* is invalid: {field} must be a " \
           rf"finite value {allowed}"
    with pytest.raises(ValueError, match="simulate: " + line):
        simulate(bad, LQR, S0, KEY, n_steps=N)
    with pytest.raises(ValueError, match="step: " + line):
        step(bad, S0, 1.0, 0.01)
    with pytest.raises(ValueError, match="simulate_batch: " + line):
        simulate_batch(batch, LQR, jnp.zeros((2, 4)), jax.random.split(KEY, 2),
                       n_steps=N)
    with pytest.raises(ValueError, match="evaluate: " + line):
        evaluate(LQR, batch, KEY, duration=5.0)


def test_step_under_jit_flags_an_invalid_plant_or_dt_with_nan():
    @jax.jit
    def run(mass, dt):
        return step(CartPoleParams().replace(cart_mass=mass), S0, 1.0, dt)

    want = step(CartPoleParams(), S0, 1.0, 0.01)
    np.testing.assert_allclose(run(1.06, 0.01), want, rtol=1e-6)
    for mass, dt in ((-1.0, 0.01), (0.0, 0.01), (1.06, 0.0), (1.06, -0.01),
                     (1.06, np.nan), (1.06, np.inf)):
        assert np.isnan(np.asarray(run(mass, dt))).all(), (mass, dt)
    assert run._cache_size() == 1  # new values, no recompilation


@pytest.mark.parametrize("dt", [0.0, -0.01, np.nan, np.inf])
def test_concrete_dt_outside_finite_positive_is_refused(dt):
    line = rf"dt = {float(dt)!r} s is invalid: dt must be a finite step > 0 s"
    with pytest.raises(ValueError, match="simulate: " + line):
        simulate(CartPoleParams(), LQR, S0, KEY, n_steps=N, dt=dt)
    with pytest.raises(ValueError, match="step: " + line):
        step(CartPoleParams(), S0, 1.0, dt)
    with pytest.raises(ValueError, match="simulate_batch: " + line):
        simulate_batch(CartPoleParams().broadcast((2,)), LQR, jnp.zeros((2, 4)),
                       jax.random.split(KEY, 2), n_steps=N, dt=dt)
    with pytest.raises(ValueError, match="evaluate: " + line):
        evaluate(LQR, CartPoleParams().broadcast((2,)), KEY, duration=5.0, dt=dt)


def test_traced_dt_in_simulate_is_flagged():
    run = jax.jit(lambda dt: simulate(CartPoleParams(), LQR, S0, KEY, n_steps=N,
                                      dt=dt))
    ok, bad = run(0.01), run(-0.01)
    want = simulate(CartPoleParams(), LQR, S0, KEY, n_steps=N, dt=0.01)
    np.testing.assert_allclose(ok.states, want.states, rtol=1e-6, atol=1e-7)
    assert not bool(ok.invalid) and bool(bad.invalid)
    assert np.isnan(np.asarray(bad.states)).all()


def test_batch_under_jit_flags_only_its_invalid_elements():
    plants = sample_params(jax.random.PRNGKey(3), n=3)
    bad = _raw(**{n: getattr(plants, n) for n in plants.asdict()} | {
        "gravity": plants.gravity.at[1].set(-9.81)})
    keys = jax.random.split(KEY, 3)
    states0 = jnp.tile(S0, (3, 1))
    r = jax.jit(lambda p: simulate_batch(p, LQR, states0, keys, n_steps=N))(bad)
    np.testing.assert_array_equal(r.invalid, [False, True, False])
    assert np.isnan(np.asarray(r.states[1])).all()
    for i in (0, 2):  # the others: each plant's own concrete rollout
        one = jax.tree_util.tree_map(lambda v, i=i: v[i], plants)
        want = simulate(one, LQR, states0[i], keys[i], n_steps=N)
        np.testing.assert_allclose(r.states[i], want.states, rtol=1e-5, atol=1e-6)
    # plants sampled under jit from an unphysical range: all flagged
    ranges = ParamRanges({"force_limit": (1.0, 2.0)})

    @jax.jit
    def sampled(lo, hi):
        ps = sample_params(KEY, ParamRanges({"force_limit": (lo, hi)}), n=3)
        return simulate_batch(ps, LQR, states0, keys, n_steps=N).invalid

    np.testing.assert_array_equal(sampled(-2.0, -1.0), [True] * 3)
    np.testing.assert_array_equal(sampled(*ranges.bounds["force_limit"]), [False] * 3)


# ------------------------------------------------------------------ shapes


def test_a_batch_of_plants_given_to_simulate_is_refused():
    plants = sample_params(KEY, n=8)
    with pytest.raises(ValueError, match=r"simulate takes one plant; got params with "
                                         r"batch shape \(8,\): use simulate_batch"):
        simulate(plants, LQR, S0, KEY, n_steps=N)


def test_simulate_batch_names_the_mismatched_sizes():
    plants = sample_params(KEY, n=8)
    keys = jax.random.split(KEY, 8)
    with pytest.raises(ValueError, match=r"params has a leading batch axis of 8 but "
                                         r"states0 has shape \(16, 4\)"):
        simulate_batch(plants, LQR, jnp.zeros((16, 4)), keys, n_steps=N)
    with pytest.raises(ValueError, match=r"key must be 8 PRNG keys .* got an array "
                                         r"of dtype uint32 and shape \(3, 2\)"):
        simulate_batch(plants, LQR, jnp.zeros((8, 4)), jax.random.split(KEY, 3),
                       n_steps=N)
    with pytest.raises(ValueError, match=r"takes a batch of plants"):
        simulate_batch(CartPoleParams(), LQR, S0, KEY, n_steps=N)


def test_per_plant_controller_without_the_flag_says_batched_controller():
    plants = sample_params(KEY, n=8)
    per_plant = model_based_from_params(plants)
    keys = jax.random.split(KEY, 8)
    with pytest.raises(ValueError, match="pass batched_controller=True"):
        simulate_batch(plants, per_plant, jnp.zeros((8, 4)), keys, n_steps=N)
    with pytest.raises(ValueError, match="pass batched_controller=True"):
        evaluate(per_plant, plants, KEY, duration=5.0)
    # a per-plant gain handed to simulate: the force is not a scalar
    gains = make_linear_feedback(jnp.tile(K_NOMINAL, (8, 1)))
    with pytest.raises(ValueError, match=r"returned a force of shape \(8,\), expected "
                                         r"a scalar.*batched_controller=True"):
        simulate(CartPoleParams(), gains, S0, KEY, n_steps=N)
    # the flag with a shared controller: its leaves lack the batch axis
    with pytest.raises(ValueError, match=r"batched_controller=True needs every leaf "
                                         r"of controller.data to have leading axis 8"):
        simulate_batch(plants, LQR, jnp.zeros((8, 4)), keys, n_steps=N,
                       batched_controller=True)
    # and with the flag, the per-plant controller runs: each plant's own rollout
    r = simulate_batch(plants, per_plant, jnp.tile(S0, (8, 1)), keys, n_steps=N,
                       batched_controller=True)
    one = jax.tree_util.tree_map(lambda v: v[5], plants)
    want = simulate(one, model_based_from_params(one), S0, keys[5], n_steps=N)
    np.testing.assert_allclose(r.states[5], want.states, rtol=1e-5, atol=1e-6)


def test_step_refuses_shapes_that_do_not_broadcast():
    plants = sample_params(KEY, n=8)
    with pytest.raises(ValueError, match=r"step: batch shapes do not broadcast "
                                         r"\(params \(8,\), state \(16,\)"):
        step(plants, jnp.zeros((16, 4)), 1.0, 0.01)
    with pytest.raises(ValueError, match=r"state must have shape \(\.\.\., 4\)"):
        step(CartPoleParams(), jnp.zeros(3), 1.0, 0.01)
    # broadcasting batches are a correct answer: each plant's own step
    got = step(plants, jnp.tile(S0, (8, 1)), 1.0, 0.01)
    for i in (0, 7):
        one = jax.tree_util.tree_map(lambda v, i=i: v[i], plants)
        np.testing.assert_allclose(got[i], step(one, S0, 1.0, 0.01), rtol=1e-6)


# ------------------------------------------------------------------ dtypes and keys


def test_unusual_state_dtypes_give_the_float_answer_or_a_clear_error():
    want = simulate(CartPoleParams(), LQR, jnp.array([0.0, 0.0, 1.0, 0.0]), KEY,
                    n_steps=N)
    for s0 in ([0, 0, 1, 0], np.array([0, 0, 1, 0]), jnp.array([0, 0, 1, 0], jnp.int8),
               jnp.array([0.0, 0.0, 1.0, 0.0], jnp.float16)):
        got = simulate(CartPoleParams(), LQR, s0, KEY, n_steps=N)
        assert got.states.dtype == want.states.dtype
        np.testing.assert_array_equal(got.states, want.states)
    for s0 in (jnp.zeros(4, bool), jnp.zeros(4, complex), "abcd", None):
        with pytest.raises(TypeError, match="simulate: state0"):
            simulate(CartPoleParams(), LQR, s0, KEY, n_steps=N)


def test_unusual_param_and_force_dtypes():
    ints = CartPoleParams(cart_mass=1, pole_mass=np.float32(0.12), force_limit=6)
    floats = CartPoleParams(cart_mass=1.0, pole_mass=0.12, force_limit=6.0)
    np.testing.assert_allclose(step(ints, S0, 2, 0.01), step(floats, S0, 2.0, 0.01),
                               rtol=1e-6)
    for bad in (True, np.array([True]), 1 + 2j, "1.0", [1.0]):
        with pytest.raises(TypeError, match="CartPoleParams.cart_mass"):
            CartPoleParams(cart_mass=bad)
    with pytest.raises(TypeError, match="step: force has dtype bool"):
        step(CartPoleParams(), S0, True, 0.01)
    with pytest.raises(TypeError, match="step: dt"):
        step(CartPoleParams(), S0, 1.0, "0.01")
    with pytest.raises(TypeError, match="params must be a jaxpole CartPoleParams"):
        simulate({"cart_mass": 1.0}, LQR, S0, KEY, n_steps=N)


def test_keys_that_are_not_prng_keys_are_refused():
    for key in (0, 1.5, jnp.zeros(3, jnp.uint32), jnp.zeros(2, jnp.float32)):
        with pytest.raises((TypeError, ValueError), match="simulate: key must be one "
                                                          "PRNG key"):
            simulate(CartPoleParams(), LQR, S0, key, n_steps=N)
    with pytest.raises(TypeError, match="evaluate: key must be one PRNG key"):
        evaluate(LQR, CartPoleParams().broadcast((2,)), 0, duration=5.0)
    # a typed key and a raw key of the same seed: the same rollout
    a = simulate(CartPoleParams(), make_constant(1.0), S0, jax.random.PRNGKey(4),
                 n_steps=N)
    b = simulate(CartPoleParams(), make_constant(1.0), S0,
                 jax.random.wrap_key_data(jax.random.PRNGKey(4)), n_steps=N)
    np.testing.assert_array_equal(a.states, b.states)


def test_evaluate_takes_lists_and_int_states0():
    plants = CartPoleParams().broadcast((2,))
    a = evaluate(LQR, plants, KEY, duration=5.0, states0=[0, 0, 0, 0])
    b = evaluate(LQR, plants, KEY, duration=5.0, states0=jnp.zeros((2, 4)))
    np.testing.assert_array_equal(a.failure, b.failure)
    np.testing.assert_array_equal(a.max_abs_x, b.max_abs_x)
    with pytest.raises(TypeError, match="evaluate: states0 has dtype bool"):
        evaluate(LQR, plants, KEY, duration=5.0, states0=jnp.zeros(4, bool))


# ------------------------------------------------------------------ study --data-dir


def test_study_data_dir_with_a_malformed_push_is_named_before_any_work(
        tmp_path, capsys, shared_data_dir):
    import shutil

    from jaxpole.cli import main

    folder = tmp_path / "data" / "complexpendulum"
    shutil.copytree(f"{shared_data_dir}/complexpendulum", folder)
    bad = folder / "Beschl008.csv"
    bad.chmod(0o644)
    bad.write_text("Time,PWM,X\n0,0.1,0.0\n")  # columns missing
    out = tmp_path / "report"
    assert main(["study", "--data-dir", str(tmp_path / "data"), "--out",
                 str(out)]) == 2
    assert not out.exists()  # refused before any work: nothing was written
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Beschl008.csv" in err[0] and "--data-dir" in err[0]
    assert "missing column" in err[0]
    # a ragged row and a time grid that runs backwards: named the same way
    with open(f"{shared_data_dir}/complexpendulum/Beschl008.csv") as fh:
        good = fh.read().splitlines()
    for text, what in (("\n".join(good[:5] + ["1,2,3"] + good[5:]), "ragged"),
                       ("\n".join(good[:1] + good[1:20][::-1]), "increasing")):
        bad.write_text(text + "\n")
        assert main(["study", "--data-dir", str(tmp_path / "data"), "--out",
                     str(out)]) == 2
        err = capsys.readouterr().err
        assert "Beschl008.csv" in err and what in err, err


def test_make_filtered_with_a_batch_of_models_needs_a_controller_per_plant():
    from jaxpole.controllers import make_filtered
    from jaxpole.plant import paper_sensor_noise

    plants = sample_params(KEY, n=8)
    with pytest.raises(ValueError, match=r"make_filtered: model is a batch of 8 "
                                         r"plants .* got leaves of shape \[\(4,\)\]"):
        make_filtered(LQR, plants, paper_sensor_noise())
    # one controller per plant: accepted, and evaluate runs it per plant
    per_plant = make_filtered(model_based_from_params(plants), plants,
                              paper_sensor_noise())
    assert per_plant.data.process_covariance.shape == (8, 4, 4)
