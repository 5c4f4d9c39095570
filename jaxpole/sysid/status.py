"""Status codes of the identification routines and the Python-side input checks.

Traced problems (inside jit/vmap) are reported as ``int32`` status codes, one per push,
per route and per experiment, so a batch of identifications never raises half way
through. Problems that the shapes or the concrete data reveal raise ``ValueError``
before tracing (`check_time_grid`, `check_signal`).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

OK = 0
NO_MOTION = 1  # the cart never moved (force below Coulomb friction, or no travel)
ILL_CONDITIONED = 2  # regression condition number above the threshold
RANK_DEFICIENT = 3  # regression singular (no excitation / fewer pushes than needed)
NONFINITE = 4  # NaN or inf in the data or the result
NONPHYSICAL = 5  # estimate outside the physical set (negative mass, friction, ...)
NOT_CONVERGED = 6  # the iterative fit did not reach its tolerance
NOT_AVAILABLE = 7  # that variant was not computed (e.g. no theta for the correction)
FORCE_NOT_CONSTANT = 8  # a push whose force varies by more than the tolerance
POOR_FIT = 9  # the model does not fit the push (RMS above the tolerance)
UNCERTAIN = 10  # a parameter's relative standard error above the threshold

MESSAGES = {
    OK: "ok",
    NO_MOTION: "no motion: the cart did not move (force below Coulomb friction?)",
    ILL_CONDITIONED: "ill-conditioned regression: the data excite the parameters "
    "poorly",
    RANK_DEFICIENT: "rank-deficient regression: no excitation (or too few "
    "pushes/forces)",
    NONFINITE: "non-finite data or result",
    NONPHYSICAL: "non-physical estimate (a mass, friction or rate <= 0)",
    NOT_CONVERGED: "iterative fit did not converge",
    NOT_AVAILABLE: "not computed (input missing)",
    FORCE_NOT_CONSTANT: "the push force is not constant (Eq. 6 needs a constant force)",
    POOR_FIT: "poor fit: the model does not fit the data (residual above the "
    "threshold)",
    UNCERTAIN: "uncertain estimate: a parameter's relative standard error is above "
    "the threshold (too little excitation: use a longer window with more motion)",
}


def status_message(code) -> str:
    """Human-readable text of a (concrete) status code."""
    return MESSAGES.get(int(code), f"unknown status {int(code)}")


def worst(*codes):
    """Combine status codes: the first non-OK in priority order, traceable.

    Priority (most severe first): NONFINITE, RANK_DEFICIENT, NO_MOTION,
    FORCE_NOT_CONSTANT, NONPHYSICAL, POOR_FIT, ILL_CONDITIONED, UNCERTAIN,
    NOT_CONVERGED, NOT_AVAILABLE.
    """
    order = (NONFINITE, RANK_DEFICIENT, NO_MOTION, FORCE_NOT_CONSTANT, NONPHYSICAL,
             POOR_FIT, ILL_CONDITIONED, UNCERTAIN, NOT_CONVERGED, NOT_AVAILABLE)
    out = jnp.asarray(OK, jnp.int32)
    for code in reversed(order):
        hit = jnp.zeros((), bool)
        for c in codes:
            hit = hit | (jnp.asarray(c) == code)
        out = jnp.where(hit, code, out)
    return out


def scaled_condition(matrix, weights=None):
    """2-norm condition number of ``matrix`` after scaling its columns to unit norm.

    The parameters of a regression have very different units (kg, kg m, kg m^2), so the
    raw condition number mostly measures units; the column-scaled one measures how
    well the data separate the parameters. ``weights`` (rows) are applied first.
    Shape ``(rows, cols)`` -> scalar. Traceable. Zero columns give ``inf``.
    """
    if weights is not None:
        matrix = matrix * weights[:, None]
    norms = jnp.linalg.norm(matrix, axis=0)
    safe = jnp.where(norms > 0, norms, 1.0)
    s = jnp.linalg.svd(matrix / safe, compute_uv=False)
    cond = s[0] / s[-1]
    return jnp.where(jnp.all(norms > 0) & (s[-1] > 0), cond, jnp.inf)


def relative_std_error(a, b, coef, w, groups=None, n_groups=1):
    """Relative standard error ``|sd(c_i) / c_i|`` of each coefficient of a
    weighted least-squares fit ``a c ~ b`` (``a (R, P)``, ``b, w (R,)``, ``coef (P,)``).

    The covariance is ``(A^T A)^-1 A^T S A (A^T A)^-1`` with ``A = w a`` and ``S``
    the residual variance of each row's group (``groups (R,)`` ints in
    ``[0, n_groups)``, static count; e.g. the cart and the pole equation, whose
    residuals differ in scale), each ``sum r^2 / n_g * n / (n - P)``. With one group
    this is ``sigma^2 (A^T A)^-1``. Rows are taken as independent, so for filtered
    or smoothed rows (correlated over the filter's time constant) the figure is a
    lower bound. Traceable; a coefficient of 0 or a singular ``A`` gives inf/NaN.
    """
    aw = a * w[:, None]
    norms = jnp.linalg.norm(aw, axis=0)
    safe = jnp.where(norms > 0, norms, 1.0)
    u, s, vt = jnp.linalg.svd(aw / safe, full_matrices=False)
    r = (a @ coef - b) * w
    on = (w > 0).astype(a.dtype)
    n = jnp.sum(on)
    p = a.shape[1]
    groups = (jnp.zeros(r.shape, jnp.int32) if groups is None
              else jnp.asarray(groups, jnp.int32))
    hot = (groups[:, None] == jnp.arange(n_groups)[None, :]).astype(a.dtype)
    count = jnp.maximum(on @ hot, 1.0)
    var = (r**2 @ hot) / count * n / jnp.maximum(n - p, 1.0)
    meat = (u * (hot @ var)[:, None]).T @ u
    sinv = jnp.where(s > 0, 1.0 / jnp.where(s > 0, s, 1.0), jnp.inf)
    left = vt.T * sinv[None, :]
    cov = left @ meat @ left.T
    sd = jnp.sqrt(jnp.abs(jnp.diagonal(cov))) / safe
    return sd / jnp.abs(coef)


def as_real_array(value, name) -> np.ndarray:
    """``value`` as a float64 NumPy array; ``TypeError`` naming ``name`` unless it
    holds real numbers (ints and floats of any width; not bool, complex, strings,
    dates or ragged nested sequences)."""
    try:
        arr = np.asarray(value)
    except ValueError as err:  # ragged nesting
        raise TypeError(f"{name} must be an array of real numbers; could not make an "
                        f"array of it ({err})") from None
    kind = arr.dtype.kind
    if kind in "iuf":
        return arr.astype(float)
    if kind == "O":
        try:
            out = arr.astype(float)
        except (TypeError, ValueError):
            out = None
        if out is not None:
            return out
    got = {"b": "booleans", "c": "complex numbers", "U": "strings", "S": "bytes",
           "M": "dates", "m": "time deltas", "O": "non-numeric objects"}.get(
        kind, f"dtype {arr.dtype}")
    raise TypeError(f"{name} must be an array of real numbers (int or float), got "
                    f"{got} (dtype {arr.dtype})")


def check_number(value, name, *, low=None, strict=False, unit="") -> float:
    """``value`` as a finite float ``>= low`` (``> low`` when ``strict``; no bound
    when ``low`` is None); ``ValueError``/``TypeError`` naming ``name`` otherwise."""
    bound = "" if low is None else f" {'>' if strict else '>='} {low:g}"
    allowed = f"a finite number{bound}" + (f" [{unit}]" if unit else "")
    arr = np.asarray(value) if not isinstance(value, str) else None
    if arr is None or arr.ndim != 0 or arr.dtype.kind not in "iuf":
        raise TypeError(f"{name} = {value!r}: allowed: {allowed}")
    v = float(arr)
    if not np.isfinite(v) or (low is not None and (v <= low if strict else v < low)):
        raise ValueError(f"{name} = {value!r}: allowed: {allowed}")
    return v


def check_time_grid(t, name="t", *, min_samples=8, rtol=1e-3) -> float:
    """Check a concrete sample-time vector; return its step h [s].

    Raises ``ValueError`` (naming ``name``) unless ``t`` is 1-D, finite, has at least
    ``min_samples`` samples, strictly increases and is uniform: every step within
    ``rtol`` (relative) of the median step.
    """
    arr = as_real_array(t, name)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-D (samples,), got shape {arr.shape}")
    if arr.size < min_samples:
        raise ValueError(
            f"{name} has {arr.size} samples; at least {min_samples} are needed"
        )
    if not np.all(np.isfinite(arr)):
        i = int(np.argmin(np.isfinite(arr)))
        raise ValueError(f"{name} contains a non-finite value at index {i}: {arr[i]!r}")
    d = np.diff(arr)
    if np.any(d <= 0):
        i = int(np.argmax(d <= 0))
        raise ValueError(
            f"{name} must be strictly increasing; {name}[{i + 1}] = {arr[i + 1]!r} "
            f"<= {name}[{i}] = {arr[i]!r}"
        )
    h = float(np.median(d))
    dev = np.abs(d - h) / h
    if np.any(dev > rtol):
        i = int(np.argmax(dev))
        raise ValueError(
            f"{name} must be uniformly sampled (steps within {rtol:g} relative of the "
            f"median {h:g} s); step {i} is {d[i]:g} s. Resample the data first"
        )
    return h


def check_signal(value, name, n, *, allow_scalar=False) -> np.ndarray:
    """Check a concrete signal against ``n`` samples; raise ``ValueError`` (or
    ``TypeError`` for a non-numeric dtype, `as_real_array`) naming it."""
    arr = as_real_array(value, name)
    if allow_scalar and arr.ndim == 0:
        if not np.isfinite(arr):
            raise ValueError(f"{name} = {float(arr)!r} must be finite")
        return arr
    if arr.ndim != 1:
        allowed = "a scalar or shape" if allow_scalar else "shape"
        raise ValueError(f"{name} must have {allowed} ({n},), got shape {arr.shape}")
    if arr.shape[0] != n:
        raise ValueError(
            f"{name} has {arr.shape[0]} samples but t has {n}: lengths must match"
        )
    if not np.all(np.isfinite(arr)):
        i = int(np.argmin(np.isfinite(arr)))
        raise ValueError(f"{name} contains NaN/inf at index {i} ({arr[i]!r})")
    return arr
