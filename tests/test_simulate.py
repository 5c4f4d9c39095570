import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from jaxpole.controller import Controller, make_controller
from jaxpole.controllers.base import make_constant, make_linear_feedback
from jaxpole.integrate import step
from jaxpole.params import CartPoleParams, sample_params
from jaxpole.plant import Realism, paper_sensor_noise
from jaxpole.simulate import simulate, simulate_batch

HANGING = jnp.array([0.0, 0.0, jnp.pi, 0.0])
# A stabilising gain for the nominal plant (LQR, Q = diag(20, 5, 100, 50), R = 1).
K_NOMINAL = jnp.array([-4.4721, -6.3036, -49.6229, -10.8670])


def test_rollout_matches_manual_step_loop(x64):
    p = CartPoleParams()
    ctrl = make_linear_feedback(K_NOMINAL)
    s0 = jnp.array([0.02, 0.0, 0.1, 0.0])
    r = simulate(p, ctrl, s0, jax.random.key(0), n_steps=50, dt=0.01)
    s = s0
    for i in range(50):
        u = jnp.clip(-jnp.dot(K_NOMINAL, s), -6.0, 6.0)
        np.testing.assert_allclose(r.forces[i], u, rtol=1e-12)
        s = step(p, s, u, 0.01)
        np.testing.assert_allclose(r.states[i + 1], s, rtol=1e-12, atol=1e-15)
    assert r.states.shape == (51, 4) and r.forces.shape == (50,)


def test_lqr_gain_balances_and_force_is_bounded(x64):
    p = CartPoleParams()
    # frictionless: without the feed-forward of Fig. 2 friction defeats plain LQR
    r = simulate(
        p,
        make_linear_feedback(K_NOMINAL),
        jnp.array([0.0, 0.0, 0.1, 0.0]),
        jax.random.key(0),
        n_steps=500,
        dt=0.01,
        friction="none",
    )
    assert float(jnp.abs(r.states[-1, 2])) < 0.02
    assert float(jnp.max(jnp.abs(r.forces))) <= 6.0
    assert float(jnp.max(jnp.abs(r.commanded))) > 0.95 * 4.96  # = 49.6229 * 0.1
    assert not bool(r.any_rail_hit) and not bool(r.any_nonfinite)


def test_rail_hit_flag():
    r = simulate(
        CartPoleParams(),
        make_constant(6.0),
        HANGING,
        jax.random.key(0),
        n_steps=200,
        dt=0.01,
    )
    hit = np.asarray(r.rail_hit)
    first = int(np.argmax(hit))
    assert hit.any() and float(r.states[first, 0]) > 0.2 >= float(
        r.states[first - 1, 0]
    )
    assert np.all(hit[first:])


def test_period_holds_force_between_samples():
    def act(data, cs, obs, key):
        return cs + 1.0, cs + 1.0  # counts its own calls

    ctrl = Controller(
        data=(), init_fn=lambda d, k: jnp.zeros(()), act_fn=act, period=0.03
    )
    r = simulate(CartPoleParams(), ctrl, HANGING, jax.random.key(0), n_steps=9, dt=0.01)
    np.testing.assert_allclose(r.commanded, [1, 1, 1, 2, 2, 2, 3, 3, 3])
    with pytest.raises(ValueError, match="whole multiple"):
        simulate(CartPoleParams(), ctrl, HANGING, jax.random.key(0), n_steps=9, dt=0.02)


def test_actuator_delay():
    ctrl = make_controller(lambda d, obs: 1.0 + 0.0 * obs[0])
    r = simulate(
        CartPoleParams(),
        ctrl,
        HANGING,
        jax.random.key(0),
        n_steps=5,
        dt=0.01,
        realism=Realism(delay_steps=2),
    )
    np.testing.assert_allclose(r.forces, [0, 0, 1, 1, 1])
    np.testing.assert_allclose(r.commanded, [1, 1, 1, 1, 1])


def test_sensor_noise_is_seeded_and_has_the_paper_variance():
    p = CartPoleParams()
    ctrl = make_constant(0.0)
    run = jax.jit(
        lambda k: simulate(
            p, ctrl, HANGING, k, n_steps=2000, dt=0.01, realism=paper_sensor_noise()
        )
    )
    a, b, c = run(jax.random.key(1)), run(jax.random.key(1)), run(jax.random.key(2))
    np.testing.assert_array_equal(a.observations, b.observations)
    assert not np.array_equal(a.observations, c.observations)
    noise = np.asarray(a.observations - a.states[:-1])
    np.testing.assert_allclose(noise.var(axis=0), 0.01, rtol=0.1)
    np.testing.assert_allclose(noise.mean(axis=0), 0.0, atol=0.01)


def test_quantisation():
    realism = Realism(quantisation=jnp.array([0.001, 0.0, 0.01, 0.0]))
    s0 = jnp.array([0.01234, 0.1, 3.1234, 0.0])
    r = simulate(
        CartPoleParams(),
        make_constant(0.0),
        s0,
        jax.random.key(0),
        n_steps=1,
        dt=0.01,
        realism=realism,
    )
    np.testing.assert_allclose(r.observations[0], [0.012, 0.1, 3.12, 0.0], atol=1e-6)


def test_nonfinite_element_is_flagged_not_propagated():
    # element 2 commands NaN once x > 0.05; the others must be unaffected
    def act(d, obs):
        return jnp.where(obs[0] > 0.05, jnp.nan, 1.0)

    ctrl = make_controller(act)
    plants = CartPoleParams().broadcast(4)
    s0 = jnp.tile(HANGING, (4, 1)).at[2, 0].set(0.06)
    s0 = s0.at[3, 3].set(jnp.inf)
    r = jax.jit(
        lambda k: simulate_batch(
            plants, ctrl, s0, jax.random.split(k, 4), n_steps=30, dt=0.01
        )
    )(jax.random.key(0))
    np.testing.assert_array_equal(r.any_nonfinite, [False, False, True, True])
    assert np.all(np.isfinite(r.states[:3]))
    np.testing.assert_array_equal(r.states[2], np.tile(s0[2], (31, 1)))  # frozen
    np.testing.assert_allclose(r.states[0], r.states[1])


def test_vmap_equals_loop_and_jit_equals_eager():
    plants = sample_params(jax.random.key(0), n=6)
    ctrl = make_linear_feedback(K_NOMINAL)
    s0 = jnp.tile(jnp.array([0.0, 0.0, 0.1, 0.0]), (6, 1))
    keys = jax.random.split(jax.random.key(1), 6)
    kw = dict(n_steps=100, dt=0.01, realism=paper_sensor_noise())
    batch = jax.jit(lambda p, s, k: simulate_batch(p, ctrl, s, k, **kw))(
        plants, s0, keys
    )
    for i in range(6):
        p = jax.tree_util.tree_map(lambda v, i=i: v[i], plants)
        one = simulate(p, ctrl, s0[i], keys[i], **kw)
        np.testing.assert_allclose(batch.states[i], one.states, rtol=2e-5, atol=1e-6)


def test_batch_of_controllers_vmaps():
    gains = jnp.stack([K_NOMINAL, 0.0 * K_NOMINAL])
    ctrl = make_linear_feedback(gains)
    plants = CartPoleParams().broadcast(2)
    s0 = jnp.tile(jnp.array([0.0, 0.0, 0.1, 0.0]), (2, 1))
    r = simulate_batch(
        plants,
        ctrl,
        s0,
        jax.random.split(jax.random.key(0), 2),
        batched_controller=True,
        n_steps=300,
        dt=0.01,
        friction="none",
    )
    assert float(jnp.abs(r.states[0, -1, 2])) < 0.05  # balanced
    assert float(jnp.max(jnp.abs(r.states[1, :, 2]))) > 1.0  # fell


def test_grad_through_closed_loop_equals_finite_differences(x64):
    s0 = jnp.array([0.0, 0.0, 0.2, 0.0])

    def cost(gain_scale, cart_mass):
        p = CartPoleParams(cart_mass=cart_mass)
        r = simulate(
            p,
            make_linear_feedback(gain_scale * K_NOMINAL * 0.3),
            s0,
            jax.random.key(0),
            n_steps=100,
            dt=0.01,
            friction="smooth",
        )
        return jnp.sum(r.states[:, 2] ** 2)

    check_grads(
        cost, (1.0, 1.06), order=1, modes=("rev",), eps=1e-6, atol=1e-5, rtol=1e-4
    )


def test_no_retracing_for_new_plants_and_gains():
    @jax.jit
    @chex.assert_max_traces(n=1)
    def run(p, gain, key):
        return simulate(
            p, make_linear_feedback(gain), HANGING, key, n_steps=20, dt=0.01
        )

    chex.clear_trace_counter()
    for i in range(3):
        p = CartPoleParams(cart_mass=1.0 + 0.1 * i)
        run(p, K_NOMINAL * (1 + i), jax.random.key(i)).states.block_until_ready()


def test_rebuilt_controllers_share_the_jit_cache():
    @jax.jit
    @chex.assert_max_traces(n=1)
    def run(ctrl, key):
        return simulate(
            CartPoleParams(), ctrl, HANGING, key, n_steps=10, dt=0.01
        ).states

    chex.clear_trace_counter()
    for i in range(3):  # a new Controller object each time, same structure
        run(make_linear_feedback(K_NOMINAL * (1 + i)), jax.random.key(i))


def test_bad_arguments():
    p, c = CartPoleParams(), make_constant(0.0)
    with pytest.raises(ValueError, match="n_steps"):
        simulate(p, c, HANGING, jax.random.key(0), n_steps=0)
    with pytest.raises(TypeError, match="Controller"):
        simulate(p, lambda obs: 0.0, HANGING, jax.random.key(0), n_steps=5)
    with pytest.raises(ValueError, match="simulate_batch"):
        simulate(p, c, jnp.zeros((3, 4)), jax.random.key(0), n_steps=5)
    with pytest.raises(ValueError, match="noise_std"):
        Realism(noise_std=jnp.array([-1.0, 0, 0, 0]))
    with pytest.raises(ValueError, match="delay_steps"):
        Realism(delay_steps=-1)
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        make_linear_feedback(jnp.zeros(3))


@pytest.mark.parametrize("friction", ["exact", "smooth"])
def test_batched_rollout_matches_independent_vectorised_numpy(x64, friction):
    # the independent NumPy plant (also the benchmark's baseline)
    from jaxpole.testing.numpy_plant import rollout_linear_feedback

    plants = sample_params(jax.random.key(0), n=32)
    s0 = np.zeros((32, 4))
    s0[:, 2] = np.random.default_rng(0).uniform(-0.15, 0.15, 32)
    r = simulate_batch(
        plants,
        make_linear_feedback(K_NOMINAL),
        jnp.asarray(s0),
        jax.random.split(jax.random.key(1), 32),
        n_steps=300,
        dt=0.01,
        friction=friction,
    )
    p = {k: np.asarray(v) for k, v in plants.asdict().items()}
    want = rollout_linear_feedback(p, s0, np.asarray(K_NOMINAL), 300, 0.01,
                                   friction=friction)
    np.testing.assert_allclose(r.states, want, rtol=1e-9, atol=1e-10)


def test_realism_checks_concrete_values_and_lets_placeholders_through():
    # ahead-of-time lowering builds a Realism of ShapeDtypeStructs: no check there
    spec = jax.ShapeDtypeStruct((4,), jnp.float32)
    lowered = jax.jit(lambda r: r.noise_std * 2).lower(
        Realism(noise_std=spec, quantisation=spec)
    )
    assert lowered.compile() is not None
    with pytest.raises(ValueError, match=r"noise_std must have shape \(4,\)"):
        Realism(noise_std=jnp.ones(3))
    with pytest.raises(ValueError, match="must be finite and >= 0"):
        Realism(quantisation=[0.0, 0.0, -1.0, 0.0])


def test_lab_sensing_steps_are_the_rigs_encoder_counts(shared_data_dir):
    # every recorded position and angle of the lab rig is a whole number of the
    # steps lab_sensing quantises to, the angle's being 2 pi / 4096
    import glob
    import os

    from jaxpole.plant import LAB_QUANTISATION, lab_sensing

    assert LAB_QUANTISATION[2] == pytest.approx(2 * np.pi / 4096, rel=1e-12)
    files = glob.glob(os.path.join(shared_data_dir, "complexpendulum", "Beschl*.csv"))
    assert files
    for path in files:
        log = np.genfromtxt(path, delimiter=",", names=True)
        for col, q in (("X", LAB_QUANTISATION[0]), ("Theta", LAB_QUANTISATION[2])):
            counts = log[col] / q
            np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    r = lab_sensing()
    np.testing.assert_array_equal(r.quantisation, np.asarray(LAB_QUANTISATION,
                                                             np.float32))
    assert np.all(np.asarray(r.noise_std) > 0)
