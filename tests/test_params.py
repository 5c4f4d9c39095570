import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpole.params import (
    FIELD_NAMES,
    CartPoleParams,
    ParamRanges,
    is_valid,
    plant_from_xi,
    sample_params,
    stack_params,
    table3_ranges,
    xi,
)


def test_nominal_values_and_derived_xi():
    p = CartPoleParams()
    assert (p.cart_mass, p.pole_mass, p.pole_com) == (1.06, 0.12, 0.22)
    # uniform pole of length 2l = 0.44 m: J = m (2l)^2 / 12 = 0.12 * 0.1936 / 12
    assert p.pole_inertia == pytest.approx(0.12 * 0.44**2 / 12)
    # docs/design.md: xi = [1.18, 0.0264, 0.007744] for the nominal plant
    np.testing.assert_allclose(xi(p), [1.18, 0.0264, 0.007744], rtol=1e-6)


def test_plant_from_xi_has_that_xi_and_the_same_motion_for_any_split():
    from jaxpole.dynamics import derivative

    ident = [1.1796, 0.0261, 0.0075]  # docs/design.md's identified xi
    p = plant_from_xi(ident, 2.0417, 4.2638)
    np.testing.assert_allclose(xi(p), ident, rtol=1e-6)
    assert (p.coulomb_friction, p.viscous_friction) == (2.0417, 4.2638)
    assert p.rail_half_length == 0.2 and p.force_limit == 6.0
    other = plant_from_xi(ident, 2.0417, 4.2638, pole_mass=0.2)
    assert float(other.pole_com) == pytest.approx(0.0261 / 0.2)
    for s in ([0.05, 0.3, 2.0, -1.0], [0.0, -0.2, 0.1, 3.0]):
        for force in (0.0, 4.0):
            np.testing.assert_allclose(derivative(p, jnp.array(s), force),
                                       derivative(other, jnp.array(s), force),
                                       rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="pole_mass"):
        plant_from_xi([1.1796, 0.0261, 0.005], 2.0, 4.0)  # J + ml^2 < (ml)^2 / m


def test_inertia_default_follows_the_given_pole():
    p = CartPoleParams(pole_mass=0.3, pole_com=0.5)
    assert p.pole_inertia == pytest.approx(0.3 * 1.0**2 / 12)
    assert CartPoleParams(pole_inertia=0.01).pole_inertia == 0.01


def test_no_derived_field_is_stored():
    assert set(FIELD_NAMES) == {
        "cart_mass",
        "pole_mass",
        "pole_com",
        "pole_inertia",
        "gravity",
        "coulomb_friction",
        "viscous_friction",
        "rail_half_length",
        "force_limit",
    }


def test_immutable_and_replace():
    p = CartPoleParams()
    with pytest.raises(dataclasses.FrozenInstanceError, match="replace"):
        p.cart_mass = 2.0
    q = p.replace(cart_mass=2.0)
    assert q.cart_mass == 2.0 and p.cart_mass == 1.06
    with pytest.raises(TypeError, match="no field"):
        p.replace(total_mass=1.0)


@pytest.mark.parametrize(
    "field,value,allowed",
    [
        ("cart_mass", 0.0, "> 0"),
        ("cart_mass", -1.0, "> 0"),
        ("pole_mass", -0.1, "> 0"),
        ("pole_com", 0.0, "> 0"),
        ("pole_inertia", -1e-3, "> 0"),
        ("gravity", 0.0, "> 0"),
        ("rail_half_length", -0.2, "> 0"),
        ("coulomb_friction", -0.5, ">= 0"),
        ("viscous_friction", -1.0, ">= 0"),
        ("force_limit", 0.0, "> 0"),
        ("force_limit", -6.0, "> 0"),
        ("cart_mass", float("nan"), "finite"),
        ("viscous_friction", float("inf"), "finite"),
    ],
)
def test_invalid_parameters_are_rejected_with_a_clear_message(field, value, allowed):
    with pytest.raises(ValueError) as err:
        CartPoleParams(**{field: value})
    msg = str(err.value)
    assert field in msg and allowed in msg and repr(float(value)) in msg


def test_invalid_element_of_a_batch_names_its_index():
    masses = jnp.array([1.0, 1.1, -0.5, 1.2])
    with pytest.raises(ValueError, match=r"cart_mass = -0.5 at batch index \(2,\)"):
        CartPoleParams().broadcast(4).replace(cart_mass=masses)


def test_traced_values_are_not_validated_but_is_valid_reports_them():
    @jax.jit
    def f(m):
        p = CartPoleParams(cart_mass=m)
        return is_valid(p)

    assert bool(f(1.0)) and not bool(f(-1.0))
    # a batch built without validation (as inside jit) with one bad element
    leaves = [jnp.full(3, v) for v in CartPoleParams().asdict().values()]
    leaves[FIELD_NAMES.index("coulomb_friction")] = jnp.array([1.0, -1.0, jnp.nan])
    batch = CartPoleParams.tree_unflatten(None, leaves)
    np.testing.assert_array_equal(jax.vmap(is_valid)(batch), [True, False, False])


def test_pytree_round_trip_and_batch():
    p = CartPoleParams()
    leaves, tree = jax.tree_util.tree_flatten(p)
    assert len(leaves) == len(FIELD_NAMES)
    q = jax.tree_util.tree_unflatten(tree, leaves)
    assert q.asdict() == p.asdict()
    batch = stack_params([p, p.replace(cart_mass=2.0)])
    assert batch.batch_shape == (2,)
    np.testing.assert_allclose(jax.vmap(xi)(batch)[:, 0], [1.18, 2.12], rtol=1e-6)


def test_sample_params_respects_table3_and_uniform_inertia():
    ps = sample_params(jax.random.key(0), table3_ranges(), n=4096)
    bounds = table3_ranges().bounds
    for name, (lo, hi) in bounds.items():
        v = np.asarray(getattr(ps, name))
        assert v.shape == (4096,)
        assert v.min() >= lo - 1e-6 and v.max() <= hi + 1e-6
        # uniform: mean near the centre, spread near (hi - lo)/sqrt(12)
        assert abs(v.mean() - (lo + hi) / 2) < 0.05 * (hi - lo)
        assert abs(v.std() - (hi - lo) / np.sqrt(12)) < 0.05 * (hi - lo)
    np.testing.assert_allclose(
        ps.pole_inertia, ps.pole_mass * ps.pole_com**2 / 3, rtol=1e-6
    )
    np.testing.assert_allclose(ps.gravity, 9.81)
    np.testing.assert_allclose(ps.force_limit, 6.0)


@pytest.mark.default_compile
@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_sample_params_same_key_same_bits_and_jittable(dtype):
    with jax.enable_x64(dtype == "float64"):
        a = sample_params(jax.random.key(3), n=16)
        b = jax.jit(lambda k: sample_params(k, n=16))(jax.random.key(3))
        c = sample_params(jax.random.key(4), n=16)
        for name in FIELD_NAMES:
            assert getattr(a, name).dtype == dtype
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert not np.array_equal(a.cart_mass, c.cart_mass)
        one = sample_params(jax.random.key(0))
        assert one.batch_shape == ()


def test_ranges_validation():
    with pytest.raises(ValueError, match="low > high"):
        ParamRanges({"cart_mass": (1.2, 1.0)})
    with pytest.raises(ValueError, match="unphysical"):
        ParamRanges({"pole_mass": (-0.1, 0.2)})
    with pytest.raises(ValueError, match="unknown field"):
        ParamRanges({"mass": (1.0, 2.0)})
    with pytest.raises(ValueError, match="unphysical"):
        ParamRanges.around(coulomb_friction=3.0)  # 2.04 - 3 < 0
    with pytest.raises(ValueError, match="positive int"):
        sample_params(jax.random.key(0), n=0)


def test_ranges_are_traced_data():
    def mean_mass(lo):
        r = ParamRanges({"cart_mass": (lo, lo + 0.1)})
        return sample_params(jax.random.key(0), r, n=64).cart_mass.mean()

    f = jax.jit(mean_mass)
    assert float(f(1.0)) == pytest.approx(1.05, abs=0.02)
    assert float(f(2.0)) == pytest.approx(2.05, abs=0.02)


def test_fields_must_be_numbers_or_arrays_of_one_shape():
    with pytest.raises(TypeError, match=r"CartPoleParams.cart_mass = \[1.0, 1.1\] "
                                        r"\(list\) is not a number or an array"):
        CartPoleParams(cart_mass=[1.0, 1.1])
    with pytest.raises(TypeError, match="gravity"):
        CartPoleParams(gravity="9.81")
    with pytest.raises(ValueError, match=r"mismatched shapes \(cart_mass \(4,\), the "
                                         r"other fields \(\)\).*broadcast"):
        CartPoleParams(cart_mass=jnp.full(4, 1.0))
    with pytest.raises(ValueError, match=r"pole_mass \(3,\)"):
        CartPoleParams().broadcast(4).replace(pole_mass=jnp.full(3, 0.1))
    # the remedies work, and one shape of every kind of number is accepted
    ok = CartPoleParams().broadcast(4).replace(cart_mass=jnp.full(4, 1.0))
    assert ok.batch_shape == (4,)
    assert CartPoleParams(cart_mass=np.float32(1.0), pole_mass=np.array(0.1),
                          pole_com=jnp.asarray(0.2), gravity=9).batch_shape == ()
    # traced construction is not checked (mixed shapes inside vmap are the caller's)
    m = jax.vmap(lambda c: CartPoleParams(cart_mass=c).cart_mass)(jnp.ones(3))
    assert m.shape == (3,)


def test_plant_from_xi_batch_has_one_shape():
    ident = jnp.asarray([[1.1796, 0.0261, 0.0075], [1.18, 0.0264, 0.007744]])
    p = plant_from_xi(ident, 2.0, 4.0)
    assert {np.shape(v) for v in p.asdict().values()} == {(2,)}
    np.testing.assert_allclose(jax.vmap(xi)(p), ident, rtol=1e-6)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_sample_params_under_jit_with_inverted_bounds_gives_nan_plants(dtype):
    with jax.enable_x64(dtype == "float64"):
        def sample(lo, hi):
            r = ParamRanges({"cart_mass": (lo, hi), "pole_mass": (0.1, 0.14)})
            return sample_params(jax.random.key(0), r, n=8)

        f = jax.jit(sample)
        good = f(jnp.asarray(1.0, dtype), jnp.asarray(1.2, dtype))
        assert np.all(jax.vmap(is_valid)(good))
        # the eager (validated) sampler's plants for a valid range (the same bits
        # under the default compilation: test_sample_params_same_key_same_bits...)
        eager = sample(1.0, 1.2)
        np.testing.assert_allclose(good.cart_mass, eager.cart_mass,
                                   rtol=4 * np.finfo(dtype).eps)
        # inverted: NaN, flagged, not every plant at the lower bound
        bad = f(jnp.asarray(1.2, dtype), jnp.asarray(1.0, dtype))
        assert np.all(np.isnan(bad.cart_mass))
        assert not np.any(jax.vmap(is_valid)(bad))
        assert np.all(np.isfinite(bad.pole_mass))  # other fields keep their samples
        nan_bound = f(jnp.asarray(jnp.nan, dtype), jnp.asarray(1.0, dtype))
        assert not np.any(jax.vmap(is_valid)(nan_bound))
        # unphysical (negative) range under jit: plants flagged by is_valid
        neg = f(jnp.asarray(-1.0, dtype), jnp.asarray(-0.5, dtype))
        assert not np.any(jax.vmap(is_valid)(neg))
