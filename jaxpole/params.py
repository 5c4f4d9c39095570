"""Physical parameters of the cart-pole, their validation and their randomisation.

`CartPoleParams` is a pytree of *primary* constants in SI units (Table 1 and Table 3 of
the paper). Nothing derived is stored: `xi(params)` derives ``[M+m, ml, J+ml^2]`` when
needed, so changing one field can never leave a stale derived one behind. A batch of
plants is the same type whose leaves carry a leading axis; `sample_params` makes one.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

# Field name -> (nominal value, constraint). Nominal values from Table 3 and Sec. 4.2.1.
_FIELDS: dict[str, tuple[float | None, str]] = {
    "cart_mass": (1.06, "positive"),
    "pole_mass": (0.12, "positive"),
    "pole_com": (0.22, "positive"),
    "pole_inertia": (None, "positive"),  # None: uniform pole of length 2l, m l^2 / 3
    "gravity": (9.81, "positive"),
    "coulomb_friction": (2.04, "nonnegative"),
    "viscous_friction": (4.26, "nonnegative"),
    "rail_half_length": (0.2, "positive"),
    "force_limit": (6.0, "positive"),
}
FIELD_NAMES: tuple[str, ...] = tuple(_FIELDS)
# What a field may hold: a real number or an array of one (concrete or traced).
_LEAF_TYPES = (int, float, np.number, np.ndarray, jax.Array)

_ALLOWED = {"positive": "a finite value > 0", "nonnegative": "a finite value >= 0"}


def uniform_pole_inertia(pole_mass, pole_com):
    """Inertia about the centre of mass of a uniform rod of length 2l: m (2l)^2 / 12.

    Args:
      pole_mass: m [kg], any shape.
      pole_com: l [m], pivot to centre of mass, broadcastable with ``pole_mass``.
    Returns:
      J [kg m^2] = m l^2 / 3.
    """
    return pole_mass * pole_com**2 / 3.0


def _is_concrete(value: Any) -> bool:
    """A value this process can read: not a tracer, and not an array whose shards
    live partly on other processes (a multi-process batch: checked under jit)."""
    if isinstance(value, jax.core.Tracer):
        return False
    return getattr(value, "is_fully_addressable", True)


def _check_leaf(name: str, value: Any) -> None:
    """TypeError unless ``value`` is a real number or a real array (bool and complex
    are refused: a mass of True or 1+2j is a mistake, not a plant)."""
    bad_type = (not isinstance(value, _LEAF_TYPES)
                or isinstance(value, bool | str | bytes))
    dtype = getattr(value, "dtype", None)
    if not bad_type and dtype is not None:
        bad_type = not (jnp.issubdtype(dtype, jnp.floating)
                        or jnp.issubdtype(dtype, jnp.integer))
    if bad_type:
        kind = f"dtype {dtype}" if dtype is not None else type(value).__name__
        raise TypeError(
            f"CartPoleParams.{name} = {_short(value)} ({kind}) is not a number or an "
            "array of real numbers; pass a float or a float array, e.g. "
            "jnp.asarray([...]) for a batch"
        )


def _short(value: Any) -> str:
    text = repr(value) if _is_concrete(value) else f"<traced {type(value).__name__}>"
    return text if len(text) <= 60 else text[:57] + "..."


def _field_ok(value, rule: str, xp):
    """The one validity rule of a field, in NumPy (``xp=np``) or traced (``jnp``)."""
    return xp.isfinite(value) & ((value > 0) if rule == "positive" else (value >= 0))


def _check_leaves(values: dict[str, Any]) -> None:
    """TypeError for a field that is not a number or an array (a list, a dict, a
    string would become several pytree leaves or none, and fail later inside vmap);
    ValueError when the concrete fields do not all have one shape (a batch carries
    its leading axis on every field, or vmap over the plant fails)."""
    for name, value in values.items():
        _check_leaf(name, value)
    shapes = {n: tuple(np.shape(v)) for n, v in values.items()}
    if len(set(shapes.values())) > 1:
        common = max(set(shapes.values()), key=list(shapes.values()).count)
        odd = ", ".join(f"{n} {s}" for n, s in shapes.items() if s != common)
        parts = f"{odd}, the other fields {common}"
        raise ValueError(
            f"CartPoleParams fields have mismatched shapes ({parts}); every field "
            "must have the same shape: build one plant and call .broadcast((B,)), "
            "or use stack_params / sample_params for a batch"
        )


@jax.tree_util.register_pytree_node_class
class CartPoleParams:
    """Primary physical constants of one cart-pole (or a batch, with a leading axis).

    All fields are SI: masses [kg], lengths [m], inertia [kg m^2], gravity [m/s^2],
    Coulomb friction [N], viscous friction [N s/m], force limit [N].

    Fields:
      cart_mass: M, mass of the cart (Table 1).
      pole_mass: m, mass of the pole.
      pole_com: l, distance from the pivot to the pole's centre of mass.
      pole_inertia: J, moment of inertia of the pole about its centre of mass. Default
        (None): a uniform pole of length 2l, ``J = m l^2 / 3``.
      gravity: g.
      coulomb_friction: F_c of Eq. (5).
      viscous_friction: k of Eq. (5).
      rail_half_length: L, half length of the slider; episodes fail at ``|x| > L``.
      force_limit: the actuator bound; applied force is clipped to ``[-f, f]``.

    Concrete values are validated on construction (`validate`); traced values (inside
    jit/vmap) are not, use `is_valid` there. Every leaf is differentiable.
    """

    __slots__ = FIELD_NAMES

    def __init__(
        self,
        cart_mass=1.06,
        pole_mass=0.12,
        pole_com=0.22,
        pole_inertia=None,
        gravity=9.81,
        coulomb_friction=2.04,
        viscous_friction=4.26,
        rail_half_length=0.2,
        force_limit=6.0,
    ):
        if pole_inertia is None:
            pole_inertia = uniform_pole_inertia(pole_mass, pole_com)
        values = dict(
            cart_mass=cart_mass,
            pole_mass=pole_mass,
            pole_com=pole_com,
            pole_inertia=pole_inertia,
            gravity=gravity,
            coulomb_friction=coulomb_friction,
            viscous_friction=viscous_friction,
            rail_half_length=rail_half_length,
            force_limit=force_limit,
        )
        for name, value in values.items():
            object.__setattr__(self, name, value)
        if all(_is_concrete(v) for v in values.values()):
            _check_leaves(values)
            self.validate()

    def __setattr__(self, name, value):
        raise dataclasses.FrozenInstanceError(
            f"CartPoleParams is immutable; use params.replace({name}=...)"
        )

    # -- pickle / copy: the default protocol restores slots with setattr, which this
    # immutable class refuses; restore them with object.__setattr__ instead (no
    # validation: the pickled plant was valid when built, or is a raw pytree). --
    def __getstate__(self):
        return {n: getattr(self, n) for n in FIELD_NAMES}

    def __setstate__(self, state):
        for name in FIELD_NAMES:
            object.__setattr__(self, name, state[name])

    # -- pytree protocol (unflatten bypasses __init__, so no validation of tracers) --
    def tree_flatten(self):
        return tuple(getattr(self, n) for n in FIELD_NAMES), None

    @classmethod
    def tree_unflatten(cls, aux, children):
        obj = object.__new__(cls)
        for name, value in zip(FIELD_NAMES, children, strict=True):
            object.__setattr__(obj, name, value)
        return obj

    def replace(self, **changes) -> CartPoleParams:
        """A copy with some fields changed (``pole_inertia`` is *not* recomputed)."""
        unknown = set(changes) - set(FIELD_NAMES)
        if unknown:
            raise TypeError(
                f"CartPoleParams has no field(s) {sorted(unknown)}; "
                f"fields are {list(FIELD_NAMES)}"
            )
        values = {n: getattr(self, n) for n in FIELD_NAMES}
        values.update(changes)
        return CartPoleParams(**values)

    def asdict(self) -> dict[str, Any]:
        return {n: getattr(self, n) for n in FIELD_NAMES}

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """Leading batch shape shared by the leaves (``()`` for one plant)."""
        return jnp.broadcast_shapes(*(jnp.shape(getattr(self, n)) for n in FIELD_NAMES))

    def broadcast(self, shape: int | tuple[int, ...]) -> CartPoleParams:
        """Every leaf broadcast to ``shape`` (e.g. ``(B,)``): a batch from one plant."""
        shape = (shape,) if isinstance(shape, int) else tuple(shape)
        leaves = [
            jnp.broadcast_to(jnp.asarray(getattr(self, n), float), shape)
            for n in FIELD_NAMES
        ]
        return CartPoleParams.tree_unflatten(None, leaves)

    def __repr__(self):
        def fmt(v):
            if np.ndim(v) == 0 and _is_concrete(v):
                return f"{float(v):.6g}"
            return f"<{type(v).__name__} shape={tuple(jnp.shape(v))}>"

        inner = ", ".join(f"{n}={fmt(getattr(self, n))}" for n in FIELD_NAMES)
        return f"CartPoleParams({inner})"

    def validate(self) -> CartPoleParams:
        """Raise ``ValueError`` naming the field, the value and what is allowed.

        Works on concrete values only (a batch is checked element by element).
        """
        for name, (_, rule) in _FIELDS.items():
            value = np.asarray(getattr(self, name), dtype=float)
            ok = _field_ok(value, rule, np)
            if not np.all(ok):
                bad_index = (
                    np.unravel_index(np.argmin(ok), value.shape) if value.ndim else ()
                )
                bad = value[bad_index] if value.ndim else value
                where = (
                    f" at batch index {tuple(int(i) for i in bad_index)}"
                    if value.ndim
                    else ""
                )
                raise ValueError(
                    f"CartPoleParams.{name} = {float(bad)!r}{where} is invalid: "
                    f"{name} must be {_ALLOWED[rule]}"
                )
        return self


def is_valid(params: CartPoleParams) -> jax.Array:
    """Traceable validity check: bool array of the batch shape (True = physical).

    The same rule as `CartPoleParams.validate` (every field finite; masses, length,
    inertia, gravity, rail and force bound > 0; friction >= 0), for traced values.
    """
    ok = jnp.asarray(True)
    for name, (_, rule) in _FIELDS.items():
        ok = ok & _field_ok(jnp.asarray(getattr(params, name)), rule, jnp)
    return ok


def is_concrete(params: CartPoleParams) -> bool:
    """True when no field is a tracer (outside jit/vmap/grad): `validate` can run."""
    return all(_is_concrete(getattr(params, n)) for n in FIELD_NAMES)


def check_plant(params: Any, where: str, *, batch: str | None = None) -> tuple:
    """The checks every public entry point makes on its ``params`` argument.

    TypeError unless ``params`` is a `CartPoleParams` with real-number fields; for
    ``batch="one"`` ValueError unless it is one plant (shape-() fields), for
    ``batch="leading"`` unless every field carries the same leading batch axis
    ``(B, ...)``; then, when every field is concrete, `validate` (ValueError naming
    the field, its value and what is allowed). Traced fields are left to `is_valid`
    (the caller flags an invalid plant inside jit). Returns the batch shape.
    """
    if not isinstance(params, CartPoleParams):
        raise TypeError(
            f"{where}: params must be a jaxpole CartPoleParams, got "
            f"{type(params).__name__}; build one with CartPoleParams(...) or "
            "sample_params"
        )
    for name in FIELD_NAMES:
        _check_leaf(name, getattr(params, name))
    shapes = {n: tuple(jnp.shape(getattr(params, n))) for n in FIELD_NAMES}
    if batch == "one" and any(shapes.values()):
        shape = params.batch_shape if len(set(shapes.values())) == 1 else sorted(
            set(shapes.values()))
        raise ValueError(
            f"{where} takes one plant; got params with batch shape {tuple(shape)}: "
            "use simulate_batch (or jax.vmap) for a batch of plants"
        )
    if batch == "leading":
        leading = {s[0] if s else None for s in shapes.values()}
        if None in leading or len(leading) != 1:
            odd = ", ".join(f"{n} {s}" for n, s in shapes.items())
            raise ValueError(
                f"{where} takes a batch of plants, every field with the same leading "
                f"axis (B,); got fields of shape {odd}: build one with "
                "stack_params, sample_params(key, n=B) or params.broadcast((B,))"
            )
    if is_concrete(params):
        try:
            params.validate()
        except ValueError as err:
            raise ValueError(f"{where}: {err}") from None
    return tuple(jnp.broadcast_shapes(*shapes.values())) if batch != "leading" else (
        tuple(shapes[FIELD_NAMES[0]][:1]))


def xi(params: CartPoleParams) -> jax.Array:
    """The identifiable inertial parameters ``xi = [M+m, ml, J+ml^2]`` (Sec. 2.3).

    Returns an array of shape ``batch_shape + (3,)`` in [kg, kg m, kg m^2].
    """
    M, m, l, J = (
        params.cart_mass,
        params.pole_mass,
        params.pole_com,
        params.pole_inertia,
    )
    return jnp.stack(jnp.broadcast_arrays(M + m, m * l, J + m * l**2), axis=-1)


def nominal() -> CartPoleParams:
    """The paper's nominal plant (Table 3, uniform pole, g = 9.81)."""
    return CartPoleParams()


def plant_from_xi(xi_, coulomb_friction, viscous_friction, *, pole_mass=0.12,
                  gravity=9.81, base: CartPoleParams | None = None) -> CartPoleParams:
    """A plant with identified ``xi = [M+m, ml, J+ml^2]`` and friction (Sec. 2.2-2.3).

    Eq. (4) depends on the masses only through xi, so any split of xi gives the same
    motion; this one keeps ``pole_mass`` m and sets ``l = ml / m``,
    ``J = (J+ml^2) - m l^2``, ``M = (M+m) - m``. The rail and force bound come from
    ``base`` (default `nominal`). ``xi_`` of shape ``(3,)`` gives one plant,
    ``(B, 3)`` a batch (every field then has shape ``(B,)``). Raises ValueError (from
    `CartPoleParams.validate`) when that split leaves a non-positive mass or inertia.
    """
    xi_ = jnp.asarray(xi_, dtype=float)
    total, ml, inertia = (xi_[..., i] for i in range(3))
    com = ml / pole_mass
    base = nominal() if base is None else base
    values = dict(
        base.asdict(), cart_mass=total - pole_mass, pole_mass=pole_mass, pole_com=com,
        pole_inertia=inertia - pole_mass * com**2, gravity=gravity,
        coulomb_friction=coulomb_friction, viscous_friction=viscous_friction,
    )
    if xi_.ndim > 1:  # a batch of xi: every field carries the batch axis
        shape = jnp.broadcast_shapes(*(jnp.shape(v) for v in values.values()))
        values = {n: jnp.broadcast_to(jnp.asarray(v, float), shape)
                  for n, v in values.items()}
    try:
        return CartPoleParams(**values)
    except ValueError as err:
        raise ValueError(
            f"plant_from_xi: xi = {np.asarray(xi_).tolist()} split with pole_mass = "
            f"{pole_mass} kg gives an invalid plant ({err}); xi needs M+m > m and "
            "J+ml^2 > (ml)^2 / m: try another pole_mass"
        ) from err


# ---------------------------------------------------------------------------------
# Randomisation (domain randomisation of Sec. 4.3, ranges of Table 3)
# ---------------------------------------------------------------------------------


@jax.tree_util.register_pytree_node_class
class ParamRanges:
    """Uniform ranges for some parameter fields, as data.

    ``bounds`` maps a field name of `CartPoleParams` to ``(low, high)``; fields not
    named are taken from the ``base`` plant given to `sample_params`. When
    ``pole_inertia`` is not randomised and ``uniform_inertia`` is True (default), J
    follows the sampled m and l as a uniform pole (``m l^2 / 3``), as the paper assumes.

    The bounds are pytree leaves (so one jit serves different ranges); the set of names
    and ``uniform_inertia`` are static.
    """

    def __init__(
        self, bounds: Mapping[str, tuple[Any, Any]], uniform_inertia: bool = True
    ):
        bounds = {k: (lo, hi) for k, (lo, hi) in dict(bounds).items()}
        unknown = set(bounds) - set(FIELD_NAMES)
        if unknown:
            raise ValueError(
                f"ParamRanges: unknown field(s) {sorted(unknown)}; "
                f"allowed fields are {list(FIELD_NAMES)}"
            )
        self.bounds = dict(sorted(bounds.items()))
        self.uniform_inertia = bool(uniform_inertia)
        leaves = [v for pair in self.bounds.values() for v in pair]
        if all(_is_concrete(v) for v in leaves):
            self.validate()

    def tree_flatten(self):
        names = tuple(self.bounds)
        children = tuple(self.bounds[n] for n in names)
        return children, (names, self.uniform_inertia)

    @classmethod
    def tree_unflatten(cls, aux, children):
        names, uniform = aux
        obj = object.__new__(cls)
        obj.bounds = dict(zip(names, children, strict=True))
        obj.uniform_inertia = uniform
        return obj

    def validate(self) -> ParamRanges:
        """Raise ``ValueError`` if a range has low > high or leaves the physical set."""
        for name, (lo, hi) in self.bounds.items():
            lo_f, hi_f = float(lo), float(hi)
            if not (np.isfinite(lo_f) and np.isfinite(hi_f)):
                raise ValueError(
                    f"ParamRanges[{name!r}] = ({lo_f}, {hi_f}) must be finite"
                )
            if lo_f > hi_f:
                raise ValueError(
                    f"ParamRanges[{name!r}] = ({lo_f}, {hi_f}) has low > high; "
                    "a range must satisfy low <= high"
                )
            rule = _FIELDS[name][1]
            if (rule == "positive" and lo_f <= 0) or (
                rule == "nonnegative" and lo_f < 0
            ):
                raise ValueError(
                    f"ParamRanges[{name!r}] = ({lo_f}, {hi_f}) admits unphysical "
                    "values: "
                    f"{name} must be {_ALLOWED[rule]}, so low must be too"
                )
        return self

    @classmethod
    def around(
        cls,
        center: CartPoleParams | None = None,
        uniform_inertia: bool = True,
        **half_widths: float,
    ) -> ParamRanges:
        """Ranges ``center.f +- half_width`` for each named field (Sec. 4.3)."""
        center = center if center is not None else CartPoleParams()
        bounds = {}
        for name, width in half_widths.items():
            if name not in FIELD_NAMES:
                raise ValueError(
                    f"ParamRanges.around: unknown field {name!r}; "
                    f"allowed: {list(FIELD_NAMES)}"
                )
            c = float(getattr(center, name))
            bounds[name] = (c - width, c + width)
        return cls(bounds, uniform_inertia=uniform_inertia)

    def __repr__(self):
        inner = ", ".join(
            f"{k}=({float(a):.4g}, {float(b):.4g})" for k, (a, b) in self.bounds.items()
        )
        return f"ParamRanges({inner}, uniform_inertia={self.uniform_inertia})"


def table3_ranges() -> ParamRanges:
    """The randomisation ranges of Table 3 (M, m, l, F_c, k; uniform pole inertia)."""
    return ParamRanges.around(
        CartPoleParams(),
        cart_mass=0.2,
        pole_mass=0.03,
        pole_com=0.04,
        coulomb_friction=0.6,
        viscous_friction=1.0,
    )


def sample_params(
    key: jax.Array,
    ranges: ParamRanges | None = None,
    n: int | None = None,
    base: CartPoleParams | None = None,
) -> CartPoleParams:
    """Sample plants uniformly from ``ranges`` (default Table 3).

    Args:
      key: PRNG key.
      ranges: `ParamRanges`; fields it does not name come from ``base``.
      n: number of plants (static). None gives one plant (scalar leaves).
      base: plant supplying the fields that are not randomised (default nominal).
    Returns:
      `CartPoleParams` with leaves of shape ``(n,)`` (or scalars when ``n`` is None).
    Jittable (``n`` static); the same key gives the same plants bit for bit.
    Under jit the ranges are not validated: a range with ``low > high`` (or a
    non-finite bound) gives NaN in that field, a range reaching unphysical values
    gives unphysical plants; `is_valid` flags both and `jaxpole.evaluate` scores them
    ``invalid_plant``.
    """
    ranges = ranges if ranges is not None else table3_ranges()
    base = base if base is not None else CartPoleParams()
    if n is not None and (not isinstance(n, int | np.integer) or n <= 0):
        raise ValueError(f"sample_params: n must be a positive int or None, got {n!r}")
    shape = () if n is None else (int(n),)
    values = {}
    keys = jax.random.split(key, len(FIELD_NAMES))
    for k, name in zip(keys, FIELD_NAMES, strict=True):
        if name in ranges.bounds:
            lo, hi = ranges.bounds[name]
            u = jax.random.uniform(k, shape, minval=lo, maxval=hi)
            # traced bounds skip `ParamRanges.validate`: an inverted (or non-finite)
            # range gives NaN plants (flagged by `is_valid`), not the lower bound
            ok = jnp.isfinite(lo) & jnp.isfinite(hi) & (lo <= hi)
            values[name] = jnp.where(ok, u, jnp.nan)
        else:
            values[name] = jnp.broadcast_to(
                jnp.asarray(getattr(base, name), float), shape
            )
    if "pole_inertia" not in ranges.bounds and ranges.uniform_inertia:
        values["pole_inertia"] = uniform_pole_inertia(
            values["pole_mass"], values["pole_com"]
        )
    return CartPoleParams.tree_unflatten(None, [values[n_] for n_ in FIELD_NAMES])


def stack_params(plants: list[CartPoleParams]) -> CartPoleParams:
    """Stack single plants into a batch with a leading axis."""
    if not plants:
        raise ValueError("stack_params: need at least one plant")
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *plants)
