"""Inertial identification by partial state-variable filtering (Sec. 2.3, Eq. 15-25).

Estimates ``xi = [M+m, ml, J+ml^2]`` from sampled ``[x, x_d, theta, theta_d]`` and the
force, without accelerations. Filtering Eq. (15) with ``G(s) = 1/(s + lambda)`` and
integrating by parts gives Eq. (21), linear in xi, for every sample time t_k:

    H(k) xi = F(k),  H(k) = A(k) - e^{-lambda t_k} A(0) - I_B(k),  F(k) = I_C(k),
    I_X(k) = int_0^{t_k} e^{-lambda (t_k - tau)} X(tau) d tau,

with A, B, C of Eq. (20). Everything hinges on the discretisation of the two filter
integrals ``I_B`` and ``I_C`` from samples every h:

* ``method="paper"`` is Eq. (22): ``I(k) = sum_i (e^{lambda h} - 1)/lambda
  e^{-lambda h (k-1-i)} X(i)`` (a rectangle rule, first order, with a weight that is
  ``e^{lambda h}`` times the exact zero-order-hold weight).
* ``method="exact"`` (default) integrates the filter exactly between samples, with the
  force zero-order held (as a digital controller applies it) and the smooth state terms
  B (and the viscous friction) interpolated linearly (first-order hold):
  ``I(k) = e^{-lambda h} I(k-1) + w0 X(k-1) + w1 X(k)``,
  ``w0 = (1 - e^{-a}(1 + a)) / (lambda^2 h)``, ``w1 = (1 - e^{-a})/lambda - w0``,
  ``a = lambda h``, and ``W = (1 - e^{-a})/lambda`` for the held force. The local error
  is O(h^3) (trapezoidal accuracy with exact exponential weights), global O(h^2).

Accuracy (h = 0.01 s, lambda = 10) is measured in tests/test_sysid_inertial.py.

Rows with ``t_k - t_0 < transient`` are discarded: they carry the filter's start-up
(short integration windows, dominated by the initial-state term). Friction: ``force``
is what acts on the cart; pass ``coulomb``/``viscous`` to subtract a (previously
identified) friction model ``F_c sign(x_d) + k x_d`` evaluated at the measured velocity
(Coulomb part held like the force, viscous part interpolated like the states).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxpole.sysid import status as st

METHODS = ("exact", "paper")


@struct.dataclass
class InertialResult:
    """Result of `identify_inertial` (a batch adds leading axes).

    Attributes:
      xi: ``(3,)`` ``[M+m, ml, J+ml^2]`` [kg, kg m, kg m^2].
      residual: RMS of ``H xi - F`` over the rows used [N s].
      relative_residual: ``||H xi - F|| / ||F||``.
      condition: condition number of the column-scaled regression matrix H_k.
      raw_condition: condition number of H_k itself (units included).
      n_rows: number of regression rows used (2 per sample after the transient).
      status: int32 status (0 ok; ILL_CONDITIONED / RANK_DEFICIENT for poor
        excitation, NONPHYSICAL for a mass matrix that is not positive definite,
        POOR_FIT when an equation's relative residual exceeds the threshold).
      equation_residual: ``(2,)`` relative residual of the cart and the pole
        equation: ``||H_j xi - F_j|| / ||[H_j1 xi_1, H_j2 xi_2, H_j3 xi_3, F_j]||``
        over the rows used (0 exact; 1 when the misfit is as large as the terms).
      relative_std: ``(3,)`` relative standard error of each xi component
        (`jaxpole.sysid.status.relative_std_error`, cart and pole rows as two
        groups); above ``max_relative_std`` the status is UNCERTAIN.
    """

    xi: jax.Array
    residual: jax.Array
    relative_residual: jax.Array
    condition: jax.Array
    raw_condition: jax.Array
    n_rows: jax.Array
    status: jax.Array
    equation_residual: jax.Array
    relative_std: jax.Array

    @property
    def total_mass(self):
        return self.xi[..., 0]

    @property
    def pole_moment(self):
        """``ml`` [kg m]."""
        return self.xi[..., 1]

    @property
    def pole_inertia_pivot(self):
        """``J + ml^2`` [kg m^2]."""
        return self.xi[..., 2]


def central_difference(t, q):
    """Second-order finite-difference derivative of samples ``q`` ``(N,)`` at ``t``.

    Central differences inside, second-order one-sided ones at both ends.
    """
    h = t[1] - t[0]
    inner = (q[2:] - q[:-2]) / (2 * h)
    first = (-3 * q[0] + 4 * q[1] - q[2]) / (2 * h)
    last = (3 * q[-1] - 4 * q[-2] + q[-3]) / (2 * h)
    return jnp.concatenate([first[None], inner, last[None]])


def _filter_weights(lam, h, method):
    a = lam * h
    decay = jnp.exp(-a)
    if method == "paper":
        c = jnp.expm1(a) / lam
        return decay, c, jnp.zeros_like(c), c
    zoh = -jnp.expm1(-a) / lam
    # w0 = (1 - e^{-a}(1 + a)) / (lam^2 h), series for small a (no cancellation).
    small = a < 1e-3
    a_s = jnp.where(small, 1.0, a)
    w0_big = (-jnp.expm1(-a_s) - a_s * jnp.exp(-a_s)) / (lam**2 * h)
    w0_small = h * (0.5 - a / 3 + a**2 / 8)
    w0 = jnp.where(small, w0_small, w0_big)
    return decay, w0, zoh - w0, zoh



def _resets(xd, coulomb):
    """Samples where the filter restarts: the cart's velocity changed sign or stopped
    (only where Coulomb friction is modelled, ``coulomb > 0``)."""
    sgn = jnp.sign(xd)
    flip = (sgn[1:] != sgn[:-1]) | (sgn[1:] == 0)
    flip = jnp.concatenate([jnp.zeros((1,), bool), flip])
    return flip & (jnp.asarray(coulomb) > 0)


def regression(t, states, force, *, lam=10.0, gravity=9.81, coulomb=0.0, viscous=0.0,
               method="exact", reset=None):
    """The stacked regression of Eq. (23)-(25): ``H (N, 2, 3)``, ``F (N, 2)``.

    Row k corresponds to sample time t_k (row 0 is identically zero); ``age (N,)`` is
    the time since the filter's last (re)start. Eq. (17) holds for any start time t0,
    so the filter restarts (``I = 0``, ``A(t0) = A(t_k)``) at the samples flagged by
    ``reset`` (default: where the cart's velocity changes sign or is zero while
    ``coulomb > 0``): across a reversal the Coulomb force switches at an unknown
    instant inside the step (and a stick-slip rig or simulator may stop the cart), so
    those steps are left out of every integral instead of corrupting all later rows.
    Jittable; differentiable in every traced argument.

    Args:
      t: ``(N,)`` uniform sample times [s]. states: ``(N, 4)`` measured states.
      force: ``(N,)`` force on the cart [N], ``force[k]`` held over
        ``[t_k, t_{k+1})``.
      lam: filter constant lambda [1/s] (traced). gravity [m/s^2], coulomb [N],
        viscous [N s/m]: traced. method: static, ``"exact"`` or ``"paper"``.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    dtype = states.dtype
    lam = jnp.asarray(lam, dtype)
    h = t[1] - t[0]
    xd, th, thd = states[:, 1], states[:, 2], states[:, 3]
    c, s = jnp.cos(th), jnp.sin(th)
    zero = jnp.zeros_like(xd)
    A = jnp.stack([jnp.stack([xd, thd * c, zero], -1),
                   jnp.stack([zero, xd * c, thd], -1)], axis=1)
    B = jnp.stack([jnp.stack([lam * xd, lam * thd * c, zero], -1),
                   jnp.stack([zero, lam * xd * c + gravity * s - xd * thd * s,
                              lam * thd], -1)], axis=1)
    held = force - coulomb * jnp.sign(xd)
    smooth = -viscous * xd
    decay, w0, w1, zoh = _filter_weights(lam, h, method)
    if method == "paper":
        c_held = jnp.stack([held + smooth, zero], -1)
        c_smooth = jnp.zeros_like(c_held)
    else:
        c_held = jnp.stack([held, zero], -1)
        c_smooth = jnp.stack([smooth, zero], -1)

    reset = _resets(xd, coulomb) if reset is None else reset

    def body(carry, k):
        ib, ic, a_ref, t_ref = carry
        ib = decay * ib + w0 * B[k - 1] + w1 * B[k]
        ic = decay * ic + zoh * c_held[k - 1] + w0 * c_smooth[k - 1] + w1 * c_smooth[k]
        r = reset[k]
        ib = jnp.where(r, 0.0, ib)
        ic = jnp.where(r, 0.0, ic)
        a_ref = jnp.where(r, A[k], a_ref)
        t_ref = jnp.where(r, t[k], t_ref)
        Hk = A[k] - jnp.exp(-lam * (t[k] - t_ref)) * a_ref - ib
        return (ib, ic, a_ref, t_ref), (Hk, ic, t[k] - t_ref)

    init = (jnp.zeros((2, 3), dtype), jnp.zeros((2,), dtype), A[0], t[0])
    _, (H, F, age) = jax.lax.scan(body, init, jnp.arange(1, t.shape[0]))
    H = jnp.concatenate([jnp.zeros((1, 2, 3), dtype), H])
    F = jnp.concatenate([jnp.zeros((1, 2), dtype), F])
    age = jnp.concatenate([jnp.zeros((1,), dtype), age])
    return H, F, age


def scaled_lstsq(a, b, w):
    """Weighted least squares ``argmin |w (a c - b)|`` with the columns of ``w a``
    scaled to unit norm before the solve (an all-zero column gets 0); ``a (N, P)``,
    ``b, w (N,)`` -> ``c (P,)``. Traceable."""
    aw = a * w[:, None]
    norms = jnp.linalg.norm(aw, axis=0)
    safe = jnp.where(norms > 0, norms, 1.0)
    coef, _, _, _ = jnp.linalg.lstsq(aw / safe, b * w)
    return coef / safe


def unwrap(theta):
    """Traceable angle unwrapping [rad] (``jnp.unwrap``; the first sample is kept)."""
    return jnp.unwrap(theta)


def informative(t, theta, *, min_excitation=20.0, window=0.5, quantum=None):
    """Samples where the pole moves above the sensor resolution (excitation weight).

    A sample is informative when the unwrapped angle spans at least
    ``min_excitation`` angle quanta within ``+-window/2`` s of it. The quantum is the
    smallest non-zero step of the angle log (the encoder resolution, 0.0015 rad on the
    complexpendulum rig) unless given. Long quasi-static stretches (balancing at the
    quantisation level, a pendulum at rest) carry mostly quantisation noise after
    differentiation and bias an equation-error fit; they are left out. Shapes
    ``(N,) -> (N,)`` bool. Traceable (``min_excitation``, ``quantum`` traced; the
    window length in samples is derived from concrete ``t`` and ``window``).
    """
    theta = unwrap(theta)
    h = float(t[1] - t[0]) if not isinstance(t, jax.core.Tracer) else None
    half = max(1, int(round(0.5 * window / h))) if h else 25
    if quantum is None:
        d = jnp.abs(jnp.diff(theta))
        quantum = jnp.min(jnp.where(d > 1e-12, d, jnp.inf))
        quantum = jnp.where(jnp.isfinite(quantum), quantum, jnp.inf)  # no motion
    n = theta.shape[0]
    pad_hi = jnp.concatenate([jnp.full((half,), -jnp.inf, theta.dtype), theta,
                              jnp.full((half,), -jnp.inf, theta.dtype)])
    pad_lo = jnp.concatenate([jnp.full((half,), jnp.inf, theta.dtype), theta,
                              jnp.full((half,), jnp.inf, theta.dtype)])
    idx = jnp.arange(n)[:, None] + jnp.arange(2 * half + 1)[None, :]
    span = jnp.max(pad_hi[idx], axis=1) - jnp.min(pad_lo[idx], axis=1)
    return span >= min_excitation * quantum


def identify_inertial_arrays(t, states, force, *, lam=10.0, gravity=9.81, coulomb=0.0,
                             viscous=0.0, transient=None, method="exact",
                             differentiate=False, max_condition=1e4,
                             reset_on_reversal=True, weight=None,
                             max_relative_residual=0.1,
                             max_relative_std=0.05) -> InertialResult:
    """Jittable core of `identify_inertial` (one experiment; vmap for a batch).

    ``states`` ``(N, 4)``; the angle is unwrapped first (a log wrapped to (-pi, pi]
    gives the same answer). ``differentiate`` (static) recomputes both velocities
    from the positions by second-order differences. ``transient`` [s] (traced;
    default ``1/lam``) drops the rows within that time of the filter's (re)start;
    ``reset_on_reversal`` (static) restarts it at velocity reversals when
    ``coulomb > 0`` (see `regression`). ``weight`` ``(N,)`` (traced, default all 1):
    rows with weight 0 are left out, and the filter restarts where a stretch of
    non-zero weight begins (`informative` gives such a weight). Status by
    `inertial_status` (``max_condition``, ``max_relative_residual``,
    ``max_relative_std`` traced). Other arguments as in `regression`.
    """
    dtype = states.dtype
    states = states.at[:, 2].set(unwrap(states[:, 2]))
    if differentiate:
        states = jnp.stack([states[:, 0], central_difference(t, states[:, 0]),
                            states[:, 2], central_difference(t, states[:, 2])], axis=1)
    finite = jnp.all(jnp.isfinite(states)) & jnp.all(jnp.isfinite(force))
    states = jnp.where(jnp.isfinite(states), states, 0.0)
    force = jnp.where(jnp.isfinite(force), force, 0.0)
    lam = jnp.asarray(lam, dtype)
    transient = 1.0 / lam if transient is None else jnp.asarray(transient, dtype)
    weight = (jnp.ones(t.shape, dtype) if weight is None
              else jnp.asarray(weight, dtype))
    on = weight > 0
    starts = on & ~jnp.concatenate([jnp.zeros((1,), bool), on[:-1]])
    reset = (_resets(states[:, 1], coulomb) if reset_on_reversal
             else jnp.zeros(t.shape, bool)) | starts
    H, F, age = regression(t, states, force, lam=lam, gravity=gravity,
                           coulomb=coulomb, viscous=viscous, method=method,
                           reset=reset)
    use = (age >= transient) & (jnp.arange(t.shape[0]) > 0) & on
    w = jnp.repeat(use.astype(dtype) * weight, 2)
    Hm = H.reshape(-1, 3)
    Fm = F.reshape(-1)
    xi = scaled_lstsq(Hm, Fm, w)
    res = (Hm @ xi - Fm) * w
    n_rows = jnp.sum(w)
    rms = jnp.linalg.norm(res) / jnp.sqrt(jnp.maximum(n_rows, 1.0))
    rel = jnp.linalg.norm(res) / jnp.maximum(jnp.linalg.norm(Fm * w), 1e-300)
    # per equation (cart, pole): ||residual|| / ||the equation's terms||, where the
    # terms are H_c xi_c (c = 1..3) and F of every row used
    terms = jnp.concatenate([H * xi, F[..., None]], axis=-1) * use[:, None, None]
    res2 = ((H @ xi - F) * use[:, None]).reshape(-1, 2)
    rel_eq = jnp.linalg.norm(res2, axis=0) / jnp.maximum(
        jnp.sqrt(jnp.sum(terms**2, axis=(0, 2))), 1e-300)
    cond = st.scaled_condition(Hm, w)
    sv = jnp.linalg.svd(Hm * w[:, None], compute_uv=False)
    raw = jnp.where(sv[-1] > 0, sv[0] / sv[-1], jnp.inf)
    rel_sd = st.relative_std_error(Hm, Fm, xi, w, jnp.arange(Hm.shape[0]) % 2, 2)
    status = inertial_status(xi, finite, cond, n_rows, rel_eq, rel_sd,
                             max_condition=max_condition,
                             max_relative_residual=max_relative_residual,
                             max_relative_std=max_relative_std)
    return InertialResult(xi=xi, residual=rms, relative_residual=rel, condition=cond,
                          raw_condition=raw, n_rows=n_rows, status=status,
                          equation_residual=rel_eq, relative_std=rel_sd)


def physical_xi(xi):
    """True when ``xi = [M+m, ml, J+ml^2]`` (``(..., 3)``) is a physical cart-pole:
    all positive and the mass matrix positive definite, ``(M+m)(J+ml^2) > (ml)^2``.
    Traceable; NaN gives False."""
    xi = jnp.asarray(xi)
    total, ml, inertia = xi[..., 0], xi[..., 1], xi[..., 2]
    return (total > 0) & (ml > 0) & (inertia > 0) & (total * inertia > ml**2)


def inertial_status(xi, finite, condition, n_rows, equation_residual, relative_std,
                    *, max_condition=1e4, max_relative_residual=0.1,
                    max_relative_std=0.05):
    """The int32 status of an xi estimate, the rule every inertial route shares:
    NONFINITE (data or xi), RANK_DEFICIENT (condition > 1e12 or < 6 rows),
    NONPHYSICAL (`physical_xi`), POOR_FIT (an equation's relative residual above
    ``max_relative_residual``), ILL_CONDITIONED (column-scaled condition above
    ``max_condition``), UNCERTAIN (a relative standard error above
    ``max_relative_std``), else OK (`jaxpole.sysid.status.worst`). Traceable; NaN
    thresholds or figures fail their check."""
    return st.worst(
        jnp.where(finite & jnp.all(jnp.isfinite(xi)), st.OK, st.NONFINITE),
        jnp.where(~jnp.isfinite(condition) | (condition > 1e12) | (n_rows < 6),
                  st.RANK_DEFICIENT, st.OK),
        jnp.where(physical_xi(xi), st.OK, st.NONPHYSICAL),
        jnp.where(condition > max_condition, st.ILL_CONDITIONED, st.OK),
        jnp.where(jnp.all(equation_residual <= max_relative_residual), st.OK,
                  st.POOR_FIT),
        jnp.where(jnp.all(relative_std <= max_relative_std), st.OK, st.UNCERTAIN),
    )


_jitted = jax.jit(identify_inertial_arrays,
                  static_argnames=("method", "differentiate", "reset_on_reversal"))


def identify_inertial(t, x, x_dot, theta, theta_dot, force, gravity=9.81, *,
                      lam=10.0, coulomb=0.0, viscous=0.0, transient=None,
                      method="exact", differentiate=False, max_condition=1e4,
                      reset_on_reversal=True, min_excitation=20.0,
                      max_relative_residual=0.1, max_relative_std=0.05,
                      min_samples=20, time_rtol=1e-3) -> InertialResult:
    """Estimate ``xi = [M+m, ml, J+ml^2]`` by partial state-variable filtering
    (Sec. 2.3, Eq. 15-25; ``method="paper"``: Eq. 22 as printed).

    Args: ``t (N,)`` uniform increasing times [s]; ``x, x_dot, theta, theta_dot
    (N,)`` [m, m/s, rad, rad/s] (theta = 0 upright); ``force (N,)`` or scalar [N],
    ``force[k]`` over ``[t_k, t_{k+1})``; gravity [m/s^2]; lam [1/s]; coulomb,
    viscous [N], [N s/m] subtracted; transient [s] (default ``1/lam``);
    ``differentiate``: velocities from the positions instead; ``min_excitation``:
    rows kept where the pole moves >= that many angle quanta within 0.5 s
    (`informative`; None or 0: all). Status (`inertial_status`): ILL_CONDITIONED
    above ``max_condition``, POOR_FIT above ``max_relative_residual`` per
    equation, UNCERTAIN above ``max_relative_std`` (relative standard error).
    Returns a concrete `InertialResult`. Raises ValueError (bad grid, NaN, lengths,
    range, method) or TypeError (non-numeric), naming the argument.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    opts = _check_options(gravity=gravity, lam=lam, coulomb=coulomb, viscous=viscous,
                          max_condition=max_condition,
                          max_relative_residual=max_relative_residual,
                          max_relative_std=max_relative_std)
    h = st.check_time_grid(t, "t", min_samples=min_samples, rtol=time_rtol)
    n = np.asarray(t).shape[0]
    sig = {name: st.check_signal(v, name, n) for name, v in
           (("x", x), ("x_dot", x_dot), ("theta", theta), ("theta_dot", theta_dot))}
    f = st.check_signal(force, "force", n, allow_scalar=True)
    f = np.broadcast_to(f, (n,))
    lam_f = opts["lam"]
    tr = 1.0 / lam_f if transient is None else st.check_number(transient,
                                                               "transient", unit="s")
    if tr < 0 or tr > (n - 4) * h:
        raise ValueError(
            f"transient = {tr:g} s must be >= 0 and leave samples to fit "
            f"(record is {(n - 1) * h:g} s long)"
        )
    states = np.stack([sig["x"], sig["x_dot"], sig["theta"], sig["theta_dot"]], axis=1)
    t_j = jnp.asarray(np.asarray(t, float))
    weight = None
    if min_excitation:
        exc = st.check_number(min_excitation, "min_excitation", low=0.0, strict=True,
                              unit="angle quanta")
        weight = informative(np.asarray(t, float), jnp.asarray(states[:, 2]),
                             min_excitation=exc).astype(t_j.dtype)
    return _jitted(t_j, jnp.asarray(states), jnp.asarray(f), transient=tr,
                   method=method, differentiate=differentiate,
                   reset_on_reversal=reset_on_reversal, weight=weight, **opts)


def _check_options(**values) -> dict:
    """The scalar options of `identify_inertial` as floats (ValueError/TypeError
    naming the bad one)."""
    rules = dict(gravity=(0.0, True, "m/s^2"), lam=(0.0, True, "1/s"),
                 coulomb=(0.0, False, "N"), viscous=(0.0, False, "N s/m"),
                 max_condition=(1.0, False, ""), max_relative_residual=(0.0, True, ""),
                 max_relative_std=(0.0, True, ""))
    return {k: st.check_number(v, k, low=rules[k][0], strict=rules[k][1],
                               unit=rules[k][2]) for k, v in values.items()}
