"""Friction identification from constant-force pushes (Sec. 2.2, Eq. 5-14).

A push: the cart starts at rest, a constant force ``F_in`` [N] is applied from the first
sample on, and the cart position ``x(t)`` [m] is sampled. With the pole stationary
relative to the cart, Eq. (6)-(7) make the cart a first-order lag in velocity, with the
step response of Eq. (10). Each push is identified by two routes of the paper:

* **transfer function** (Eq. 8-9), giving ``p1 = (F_in - F_c) / (F_in (M+m))`` and
  ``p2 = k / (M+m)``. Here it is the continuous-time equation-error estimator that
  initialises transfer-function fitting (the integral, "state-variable" form of Eq. 7):
  integrating ``x_dd + p2 x_d = p1 F_in`` twice from rest gives
  ``x(t) = x0 + c t + p1 F_in t^2 / 2 - p2 int_0^t x ds`` (``c = p2 x0``), linear in
  ``[x0, c, p1 F_in, p2]`` — one least-squares solve, no iteration. Integral by the
  cumulative trapezoid rule.
* **curve fit** (Eq. 10-11), giving ``p3 = (F_in - F_c)/k`` and ``p4 = k/(M+m)``: an
  output-error Levenberg-Marquardt fit of ``x(t) = x0 + p3 (t - (1 - e^{-p4 t})/p4)``
  (Jacobian by ``jax.jacfwd``, fixed iteration count, Marquardt damping), started from
  the transfer-function estimate.

The two routes use different estimators (equation error versus output error), so their
agreement is a real consistency check. Eq. (12)-(14) then combine the pushes by least
squares for ``kp = [M+m, F_c, k]``, once per route: rows ``[p1 F, 1, 0] kp = F``,
``[p2, 0, -1] kp = 0`` (route 1) and ``[0, 1, p3] kp = F``, ``[p4, 0, -1] kp = 0``
(route 2). At least two different forces are needed.

**Pole correction.** Eq. (6) assumes the pole does not move relative to the cart. A
real (and jaxpole's) pole swings during the push: the cart then does not obey Eq. (10),
but the system's horizontal centre of mass ``x_c = x + r sin(theta)``,
``r = ml/(M+m)``, obeys ``(M+m) x_c_dd = F - F_c - k x_d`` exactly (horizontal
momentum). Integrating once from rest: ``(M+m) x_c_d + k (x - x0) = (F - F_c) t``, so

    x(t) - x0 + r (sin th(t) - sin th(0)) = p1 F t^2/2 - p2 int_0^t (x - x0) ds

exactly (route 1, one more regressor), and for route 2 the exact solution is
``x = x0 + p3 g(t; p4) - r y(t; p4)`` with ``y`` the response of ``1/(s + p4)`` to
``d sin(theta)/dt`` (computed exactly for ``sin theta`` linear between samples). When
``theta`` is recorded, both routes are also run with this correction (``r`` estimated
per push, or fixed by ``pole_ratio``) and reported beside the paper's. On pushes
simulated by jaxpole (pole hanging, 3-6 N) the paper's route is biased by the swing
(see the tests and the report), the corrected one is not.

Pushes in the negative direction are mirrored (``x -> -x``, ``theta -> -theta``).
All array functions are written for one push or one experiment; batch with vmap.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxpole.sysid import status as st

# --------------------------------------------------------------------------------------
# Result pytrees
# --------------------------------------------------------------------------------------


@struct.dataclass
class FrictionRoute:
    """One identification route over all pushes of one experiment (P pushes).

    Attributes:
      params: ``(P, 2)`` per-push parameters, ``[p1, p2]`` (Eq. 9, units [1/kg],
        [1/s]) for the transfer-function route or ``[p3, p4]`` (Eq. 11, [m/s], [1/s])
        for the curve fit.
      offset: ``(P,)`` fitted initial position x0 [m].
      pole_ratio: ``(P,)`` ``r = ml/(M+m)`` [m] used by the correction (0 for the
        paper's uncorrected route).
      rms: ``(P,)`` RMS of ``x_measured - x_model`` [m] over the push (fit quality).
      push_status: ``(P,)`` int32 status of each push's fit.
      kp: ``(3,)`` ``[M+m, F_c, k]`` [kg, N, N s/m] from Eq. (12)-(14).
      condition: column-scaled condition number of the stacked Eq. (13) matrix.
      status: int32 status of ``kp``.
    """

    params: jax.Array
    offset: jax.Array
    pole_ratio: jax.Array
    rms: jax.Array
    push_status: jax.Array
    kp: jax.Array
    condition: jax.Array
    status: jax.Array


ROUTE_NAMES = ("curve_fit_com", "transfer_function_com", "curve_fit",
               "transfer_function")


@struct.dataclass
class FrictionResult:
    """Friction identification of one experiment (a batch adds leading axes).

    Attributes:
      total_mass, coulomb, viscous: the primary estimate ``M+m`` [kg], ``F_c`` [N],
        ``k`` [N s/m]: the curve-fit route, pole-corrected when theta was given; when
        that route fails, the first route with status ok in the order
        `ROUTE_NAMES` (the transfer-function route beside it, then the paper's
        uncorrected ones). `headline` names it.
      status: int32 status of the primary estimate.
      route: int32 index into `ROUTE_NAMES` of the route the primary estimate is.
      transfer_function, curve_fit: the paper's two routes (Eq. 8-9, 10-11).
      transfer_function_com, curve_fit_com: the same routes with the centre-of-mass
        pole correction (status `NOT_AVAILABLE` when no theta was given).
      force: ``(P,)`` push force [N] (mean over the push, signed).
      force_spread: ``(P,)`` relative spread (std / |mean|) of a per-sample force.
      travel: ``(P,)`` distance travelled [m]; n_samples: ``(P,)`` samples used.
      push_status: ``(P,)`` worst status of each push over the computed routes.
      corrected: static, whether the pole correction was computed.
    """

    total_mass: jax.Array
    coulomb: jax.Array
    viscous: jax.Array
    status: jax.Array
    route: jax.Array
    transfer_function: FrictionRoute
    curve_fit: FrictionRoute
    transfer_function_com: FrictionRoute
    curve_fit_com: FrictionRoute
    force: jax.Array
    force_spread: jax.Array
    travel: jax.Array
    n_samples: jax.Array
    push_status: jax.Array
    corrected: bool = struct.field(pytree_node=False, default=False)

    @property
    def kp(self):
        """``[M+m, F_c, k]`` of the primary estimate, shape ``(..., 3)``."""
        return jnp.stack([self.total_mass, self.coulomb, self.viscous], axis=-1)

    @property
    def headline(self) -> str:
        """Name of the route giving the primary estimate (concrete results)."""
        return ROUTE_NAMES[int(self.route)]

    def routes(self) -> dict[str, FrictionRoute]:
        """The computed routes by name (corrected ones only when computed)."""
        out = {"transfer_function": self.transfer_function,
               "curve_fit": self.curve_fit}
        if self.corrected:
            out["transfer_function_com"] = self.transfer_function_com
            out["curve_fit_com"] = self.curve_fit_com
        return out


# --------------------------------------------------------------------------------------
# Model pieces (Eq. 10)
# --------------------------------------------------------------------------------------


def step_response_shape(tau, rate):
    """``g(tau) = tau - (1 - exp(-rate tau)) / rate`` [s] of Eq. (10), stably.

    ``x(t) = x0 + p3 g(t; p4)``. Series for ``|rate tau| < 1e-3`` (no cancellation).
    Any shape (broadcast); differentiable in both arguments.
    """
    z = rate * tau
    small = jnp.abs(z) < 1e-3
    zs = jnp.where(small, 1.0, z)
    one_minus_phi = jnp.where(
        small, z / 2 - z**2 / 6 + z**3 / 24, 1.0 + jnp.expm1(-zs) / zs
    )
    return tau * one_minus_phi


def _exp_filter(rate, t, s):
    """Response ``y`` of ``1/(s + rate)`` to ``ds/dt``, ``s`` linear between samples.

    ``y_0 = 0``, ``y_n = e^{-rate h} y_{n-1} + w (s_n - s_{n-1})`` with
    ``w = (1 - e^{-rate h})/(rate h)``
    (exact for piecewise-linear s). Shapes ``(N,)``.
    """
    h = jnp.diff(t)
    z = rate * h
    decay = jnp.exp(-z)
    zs = jnp.where(jnp.abs(z) < 1e-6, 1.0, z)
    weight = jnp.where(jnp.abs(z) < 1e-6, 1.0 - z / 2, -jnp.expm1(-zs) / zs)
    ds = jnp.diff(s)

    def body(y, inp):
        e, w, d = inp
        y = e * y + w * d
        return y, y

    _, ys = jax.lax.scan(body, jnp.zeros((), s.dtype), (decay, weight, ds))
    return jnp.concatenate([jnp.zeros((1,), s.dtype), ys])


def _cumtrapz(t, x):
    inc = 0.5 * jnp.diff(t) * (x[1:] + x[:-1])
    return jnp.concatenate([jnp.zeros((1,), x.dtype), jnp.cumsum(inc)])


def _weighted_lstsq(a, b, w):
    """Least squares ``min ||w (a c - b)||`` with column scaling; also the condition."""
    aw = a * w[:, None]
    norms = jnp.linalg.norm(aw, axis=0)
    safe = jnp.where(norms > 0, norms, 1.0)
    coef, _, _, _ = jnp.linalg.lstsq(aw / safe, b * w)
    return coef / safe, st.scaled_condition(a, w)


# --------------------------------------------------------------------------------------
# One push
# --------------------------------------------------------------------------------------


def _route1(tau, x, s, mask, ratio_mode, ratio_prior):
    """Transfer-function route (integral equation error). Returns x0, a, p2, r, cond."""
    ix = _cumtrapz(tau, x)
    ds = s - s[0]
    cols = [jnp.ones_like(tau), tau, 0.5 * tau**2, -ix]
    target = x
    if ratio_mode == "estimate":
        cols.append(-ds)
    elif ratio_mode == "fixed":
        target = x + ratio_prior * ds
    coef, cond = _weighted_lstsq(jnp.stack(cols, axis=1), target, mask)
    x0, a, p2 = coef[0], coef[2], coef[3]
    if ratio_mode == "estimate":
        r = coef[4]
    elif ratio_mode == "fixed":
        r = jnp.asarray(ratio_prior, x.dtype)
    else:
        r = jnp.zeros((), x.dtype)
    return x0, a, p2, r, cond


def _model_x(p, tau, s, with_pole=True):
    """Route-2 model ``x0 + p3 g(tau; p4) - r y(tau; p4)``; p = [x0, p3, p4, r]."""
    x0, p3, p4, r = p[0], p[1], p[2], p[3]
    out = x0 + p3 * step_response_shape(tau, p4)
    if with_pole:
        out = out - r * _exp_filter(p4, tau, s - s[0])
    return out


def _levenberg_marquardt(residual, p0, free, n_iter, data_scale=1.0):
    """Damped Gauss-Newton with Marquardt scaling; ``free`` masks fixed parameters.

    Returns ``(p, converged)``. Converged when the residual is orthogonal to the
    Jacobian's columns to 1e-4 (cosine, the first-order optimality test), or when the
    residual is at the rounding level of the arithmetic: RMS residual below
    ``16 eps data_scale`` (``eps`` of the dtype, ``data_scale`` the largest |data|);
    the cosine tolerance is ``max(1e-4, 16 eps data_scale / rms)``: rounding noise of
    ``eps data_scale`` per sample has a random direction, so near an exact fit in
    float32 the computed cosine cannot reach 1e-4 (the old test called every exact
    float32 fit unconverged).
    """
    fixed = 1.0 - free

    def cost(p):
        r = residual(p)
        return jnp.sum(r * r)

    def body(carry, _):
        p, mu, c = carry
        r = residual(p)
        jac = jax.jacfwd(residual)(p) * free
        g = jac.T @ r
        hess = jac.T @ jac
        d = jnp.diag(hess) + fixed + 1e-30
        step = -jnp.linalg.solve(hess + mu * jnp.diag(d) + jnp.diag(fixed), g)
        p_new = p + step * free
        c_new = cost(p_new)
        accept = jnp.isfinite(c_new) & (c_new <= c)
        p = jnp.where(accept, p_new, p)
        c = jnp.where(accept, c_new, c)
        mu = jnp.clip(jnp.where(accept, mu * 0.3, mu * 10.0), 1e-12, 1e12)
        return (p, mu, c), None

    (p, _, _), _ = jax.lax.scan(
        body, (p0, jnp.asarray(1e-3, p0.dtype), cost(p0)), None, length=n_iter
    )
    r = residual(p)
    jac = jax.jacfwd(residual)(p) * free
    cos = jnp.abs(jac.T @ r) / (
        jnp.linalg.norm(jac, axis=0) * jnp.linalg.norm(r) + 1e-300
    )
    # rounding of the model and the data (~eps data_scale per sample) limits how
    # orthogonal a computed residual can be: relax the cosine test to that level
    eps = jnp.finfo(p.dtype).eps
    n = jnp.maximum(jnp.sum(r != 0), 1.0)
    rms = jnp.linalg.norm(r) / jnp.sqrt(n)
    noise = eps * jnp.maximum(data_scale, 1e-30)
    tol = jnp.maximum(1e-4, 16 * noise / jnp.maximum(rms, 1e-300))
    cos = jnp.where(free > 0, cos, 0.0)  # a fixed parameter's column is zero
    converged = jnp.all(cos < tol) | (rms < 16 * noise) | (jnp.linalg.norm(r) < 1e-12)
    return p, converged


def fit_push(t, x, force, mask, theta=None, *, ratio_mode="none", pole_ratio=0.0,
             n_iter=40, min_travel=2e-3, max_relative_rms=0.01):
    """Both routes of Sec. 2.2 on one (padded) push. Jittable, vmappable.

    Args:
      t: ``(N,)`` sample times [s], increasing (padding continues the grid).
      x: ``(N,)`` cart position [m]; force: scalar push force [N] (> 0 or < 0).
      mask: ``(N,)`` 1 for real samples, 0 for padding (real samples first).
      theta: ``(N,)`` pole angle [rad] or None (needed unless ``ratio_mode="none"``).
      ratio_mode: static; ``"none"`` (the paper's Eq. 10), ``"estimate"`` (pole
        correction with ``r`` fitted) or ``"fixed"`` (correction with ``pole_ratio``).
      pole_ratio: ``r = ml/(M+m)`` [m] for ``"fixed"`` (traced).
      n_iter: static Levenberg-Marquardt iterations.
      min_travel: travel [m] below which the push counts as not moving (traced).
      max_relative_rms: curve-fit (output-error) RMS / travel above which the push
        is POOR_FIT in both routes (it does not follow Eq. 10, so neither route's
        parameters mean what Eq. 12 assumes; traced).
    Returns:
      dict of per-push arrays: ``p12`` (2,), ``p34`` (2,), offsets, ratios, rms and
      status of each route, ``travel``.
    """
    dtype = x.dtype
    sgn = jnp.where(force < 0, -1.0, 1.0).astype(dtype)
    fabs = jnp.abs(force)
    x = sgn * x
    mask = mask.astype(dtype)
    tau = t - t[0]
    s = (jnp.zeros_like(x) if theta is None else sgn * jnp.sin(theta))
    finite = jnp.all(jnp.isfinite(jnp.where(mask > 0, x, 0.0))) & jnp.all(
        jnp.isfinite(jnp.where(mask > 0, s, 0.0))) & jnp.isfinite(force)
    x = jnp.where(jnp.isfinite(x), x, 0.0)
    s = jnp.where(jnp.isfinite(s), s, 0.0)
    xm = jnp.where(mask > 0, x, x[0])
    travel = jnp.max(xm) - jnp.min(xm)
    n_valid = jnp.sum(mask)

    x0, a, p2, r1, cond1 = _route1(tau, x, s, mask, ratio_mode, pole_ratio)
    p1 = a / fabs
    ok1 = (p2 > 0) & (a > 0) & jnp.isfinite(p2) & jnp.isfinite(a)
    rate0 = jnp.where(ok1, p2, 3.0 / jnp.maximum(tau[-1], 1e-3))
    p3_0 = jnp.where(ok1, a / jnp.where(ok1, p2, 1.0), travel / jnp.maximum(
        jnp.sum(mask * jnp.gradient(tau)), 1e-3))
    free = jnp.array([1.0, 1.0, 1.0, 1.0 if ratio_mode == "estimate" else 0.0], dtype)
    p0 = jnp.stack([x0, p3_0, rate0, r1]).astype(dtype)

    def residual(p):
        return mask * (_model_x(p, tau, s, ratio_mode != "none") - x)

    scale = jnp.max(jnp.abs(mask * x))
    p, converged = _levenberg_marquardt(residual, p0, free, n_iter, scale)
    denom = jnp.sqrt(jnp.maximum(n_valid, 1.0))
    rms2 = jnp.linalg.norm(residual(p)) / denom
    p_r1 = jnp.stack([x0, a / jnp.where(ok1, p2, 1.0), rate0, r1])
    rms1 = jnp.linalg.norm(residual(p_r1)) / denom

    moving = travel >= min_travel
    base = jnp.where(~finite, st.NONFINITE, jnp.where(~moving, st.NO_MOTION, st.OK))
    bad1 = ~(ok1 & (p1 > 0))
    poor_tol = max_relative_rms * jnp.maximum(travel, 1e-12)
    status1 = st.worst(base, jnp.where(bad1, st.NONPHYSICAL, st.OK),
                       jnp.where(~jnp.isfinite(cond1), st.RANK_DEFICIENT, st.OK),
                       jnp.where(rms2 > poor_tol, st.POOR_FIT, st.OK))
    bad2 = ~((p[1] > 0) & (p[2] > 0) & jnp.all(jnp.isfinite(p)))
    status2 = st.worst(base, jnp.where(bad2, st.NONPHYSICAL, st.OK),
                       jnp.where(converged, st.OK, st.NOT_CONVERGED),
                       jnp.where(rms2 > poor_tol, st.POOR_FIT, st.OK))
    # a push that never moved says nothing else: report that, not its side effects
    no_motion = finite & ~moving
    status1 = jnp.where(no_motion, st.NO_MOTION, status1)
    status2 = jnp.where(no_motion, st.NO_MOTION, status2)
    return dict(
        p12=jnp.stack([p1, p2]), p34=jnp.stack([p[1], p[2]]),
        offset1=sgn * x0, offset2=sgn * p[0], ratio1=r1, ratio2=p[3],
        rms1=rms1, rms2=rms2, status1=status1, status2=status2,
        travel=travel, n_valid=n_valid,
    )


# --------------------------------------------------------------------------------------
# Eq. (12)-(14)
# --------------------------------------------------------------------------------------


def combine_pushes(pa, pb, force, valid, *, route, max_condition=1e4):
    """Least squares of Eq. (12)-(14) for ``kp = [M+m, F_c, k]``. Jittable.

    Args:
      pa, pb: ``(P,)`` ``p1, p2`` (``route="transfer_function"``) or ``p3, p4``
        (``route="curve_fit"``; static).
      force: ``(P,)`` push force magnitudes [N]; valid: ``(P,)`` bool, pushes used.
      max_condition: condition number above which the status is ILL_CONDITIONED.
    Returns:
      ``(kp (3,), condition, status)``.
    """
    zero, one = jnp.zeros_like(pa), jnp.ones_like(pa)
    if route == "transfer_function":
        row1 = jnp.stack([pa * force, one, zero], axis=1)
    else:
        row1 = jnp.stack([zero, one, pa], axis=1)
    row2 = jnp.stack([pb, zero, -one], axis=1)
    w = valid.astype(pa.dtype)
    a = jnp.concatenate([row1, row2])
    a = jnp.where(jnp.isfinite(a), a, 0.0)
    b = jnp.concatenate([force, zero])
    ww = jnp.concatenate([w, w])
    kp, cond = _weighted_lstsq(a, b, ww)
    fmax = jnp.max(jnp.where(valid, force, -jnp.inf))
    fmin = jnp.min(jnp.where(valid, force, jnp.inf))
    distinct = (jnp.sum(w) >= 2) & (fmax - fmin > 1e-6 * jnp.abs(fmax))
    status = st.worst(
        jnp.where(~distinct | ~jnp.isfinite(cond) | (cond > 1e12),
                  st.RANK_DEFICIENT, st.OK),
        jnp.where(jnp.all(jnp.isfinite(kp)), st.OK, st.NONFINITE),
        jnp.where((kp[0] > 0) & (kp[1] >= 0) & (kp[2] >= 0), st.OK, st.NONPHYSICAL),
        jnp.where(cond > max_condition, st.ILL_CONDITIONED, st.OK),
    )
    return kp, cond, status


def _route(fits, key_p, key_off, key_r, key_rms, key_status, force, route,
           max_condition):
    params = fits[key_p]
    ok = fits[key_status] == st.OK
    kp, cond, status = combine_pushes(params[:, 0], params[:, 1], jnp.abs(force), ok,
                                      route=route, max_condition=max_condition)
    return FrictionRoute(params=params, offset=fits[key_off], pole_ratio=fits[key_r],
                         rms=fits[key_rms], push_status=fits[key_status], kp=kp,
                         condition=cond, status=status)


def _unavailable(like: FrictionRoute) -> FrictionRoute:
    nan = jax.tree_util.tree_map(lambda a: jnp.full_like(a, jnp.nan)
                                 if jnp.issubdtype(a.dtype, jnp.floating)
                                 else jnp.full_like(a, st.NOT_AVAILABLE), like)
    return nan


def identify_friction_arrays(t, x, force, mask, theta=None, *, pole_ratio=None,
                             n_iter=40, min_travel=2e-3, max_force_spread=0.05,
                             max_condition=1e4, max_relative_rms=0.01,
                             force_spread=None) -> FrictionResult:
    """Friction identification of one experiment from padded arrays (jittable core).

    Args:
      t, x: ``(P, N)`` times [s] and cart positions [m] of P pushes, padded to N.
      force: ``(P,)`` or ``(P, N)`` force [N] (per-sample forces are averaged over the
        push; a relative spread above ``max_force_spread`` gives FORCE_NOT_CONSTANT).
      mask: ``(P, N)`` 1 for real samples, 0 for padding.
      theta: ``(P, N)`` pole angle [rad] or None; when given the pole-corrected routes
        are computed too and the primary estimate is the corrected curve fit.
      pole_ratio: None (estimate ``r = ml/(M+m)`` per push) or a value [m] (static
        choice of None; value traced).
      force_spread: ``(P,)`` relative force spread, if already computed (then
        ``force`` is the ``(P,)`` mean force).
      n_iter: static LM iterations. min_travel, max_force_spread, max_condition,
        max_relative_rms: traced thresholds (see `fit_push`, `combine_pushes`).
    Returns:
      `FrictionResult`. Vmap over a leading experiment axis for a batch.
    """
    mask = jnp.asarray(mask)
    x = jnp.asarray(x)
    dtype = x.dtype
    mask_f = mask.astype(dtype)
    force = jnp.asarray(force, dtype)
    if force.ndim == 2:
        n = jnp.maximum(jnp.sum(mask_f, axis=1), 1.0)
        fmean = jnp.sum(force * mask_f, axis=1) / n
        var = jnp.sum(mask_f * (force - fmean[:, None]) ** 2, axis=1) / n
        spread = jnp.sqrt(var) / jnp.maximum(jnp.abs(fmean), 1e-12)
    else:
        fmean = force
        spread = (jnp.zeros_like(force) if force_spread is None
                  else jnp.asarray(force_spread, dtype))

    def fits_for(mode, prior, th):
        fn = lambda tt, xx, ff, mm, thh: fit_push(  # noqa: E731
            tt, xx, ff, mm, thh, ratio_mode=mode, pole_ratio=prior, n_iter=n_iter,
            min_travel=min_travel, max_relative_rms=max_relative_rms)
        if th is None:
            return jax.vmap(lambda a, b, c, d: fn(a, b, c, d, None))(t, x, fmean, mask)
        return jax.vmap(fn)(t, x, fmean, mask, th)

    spread_status = jnp.where(spread > max_force_spread, st.FORCE_NOT_CONSTANT, st.OK)

    def with_spread(fits):
        for k in ("status1", "status2"):
            fits[k] = jax.vmap(st.worst)(fits[k], spread_status)
        return fits

    paper = with_spread(fits_for("none", 0.0, None))
    tf = _route(paper, "p12", "offset1", "ratio1", "rms1", "status1", fmean,
                "transfer_function", max_condition)
    cf = _route(paper, "p34", "offset2", "ratio2", "rms2", "status2", fmean,
                "curve_fit", max_condition)
    corrected = theta is not None
    if corrected:
        mode = "estimate" if pole_ratio is None else "fixed"
        prior = 0.0 if pole_ratio is None else pole_ratio
        com = with_spread(fits_for(mode, prior, jnp.asarray(theta, dtype)))
        tf_c = _route(com, "p12", "offset1", "ratio1", "rms1", "status1", fmean,
                      "transfer_function", max_condition)
        cf_c = _route(com, "p34", "offset2", "ratio2", "rms2", "status2", fmean,
                      "curve_fit", max_condition)
        order = (cf_c, tf_c, cf, tf)
        push_status = jax.vmap(st.worst)(paper["status1"], paper["status2"],
                                         com["status1"], com["status2"])
    else:
        tf_c, cf_c = _unavailable(tf), _unavailable(cf)
        order = (cf, tf)
        push_status = jax.vmap(st.worst)(paper["status1"], paper["status2"])
    # headline: the first route in `order` with status ok, else the first route
    offset = 0 if corrected else 2
    ok = jnp.stack([r.status == st.OK for r in order])
    pick = jnp.where(jnp.any(ok), jnp.argmax(ok), 0)
    kps = jnp.stack([r.kp for r in order])
    statuses = jnp.stack([r.status for r in order])
    return FrictionResult(
        total_mass=kps[pick, 0], coulomb=kps[pick, 1], viscous=kps[pick, 2],
        status=statuses[pick], route=(pick + offset).astype(jnp.int32),
        transfer_function=tf, curve_fit=cf,
        transfer_function_com=tf_c, curve_fit_com=cf_c, force=fmean,
        force_spread=spread, travel=paper["travel"], n_samples=paper["n_valid"],
        push_status=push_status, corrected=corrected,
    )


# --------------------------------------------------------------------------------------
# Python entry point
# --------------------------------------------------------------------------------------


def pad_pushes(pushes: Sequence, *, min_samples: int = 8, time_rtol: float = 1e-3,
               length: int | None = None):
    """Validate pushes and pad them into arrays (Python side, concrete data).

    Args:
      pushes: sequence of ``(t, x, force)`` or ``(t, x, force, theta)``; ``t``, ``x``
        (and ``theta``) 1-D of equal length, ``force`` a scalar or per-sample array.
      min_samples: fewest samples a push may have.
      time_rtol: allowed relative deviation of a time step from the push's median.
      length: pad to this many samples (default: the longest push).
    Returns:
      dict ``t, x, force, mask`` (and ``theta`` when every push has one) as NumPy
      arrays ``(P, N)`` (force ``(P,)`` or ``(P, N)``).
    Raises:
      ValueError naming the push and the problem (too few samples, non-uniform or
      non-increasing time, NaN, mismatched lengths, mixed theta/no-theta).
    """
    pushes = _check_structure(pushes)
    lens, parts = [], []
    has_theta = None
    for i, push in enumerate(pushes):
        this_theta = len(push) == 4 and push[3] is not None
        if has_theta is None:
            has_theta = this_theta
        elif has_theta != this_theta:
            raise ValueError(
                "either every push or none must carry theta; "
                f"pushes[{i}] differs from pushes[0]"
            )
        name = f"pushes[{i}]"
        t = np.asarray(push[0], float)
        st.check_time_grid(t, f"{name}.t", min_samples=min_samples, rtol=time_rtol)
        n = t.shape[0]
        x = st.check_signal(push[1], f"{name}.x", n)
        f = st.check_signal(push[2], f"{name}.force", n, allow_scalar=True)
        th = st.check_signal(push[3], f"{name}.theta", n) if this_theta else None
        lens.append(n)
        parts.append((t, x, f, th))
    n_max = max(lens) if length is None else int(length)
    if n_max < max(lens):
        raise ValueError(
            f"length={length} is shorter than the longest push ({max(lens)})")
    per_sample = any(np.ndim(p[2]) == 1 for p in parts)
    P = len(parts)
    out_t = np.zeros((P, n_max))
    out_x = np.zeros((P, n_max))
    out_m = np.zeros((P, n_max))
    out_f = np.zeros((P, n_max)) if per_sample else np.zeros(P)
    out_th = np.zeros((P, n_max)) if has_theta else None
    for i, (t, x, f, th) in enumerate(parts):
        n = t.shape[0]
        h = np.median(np.diff(t))
        out_t[i, :n] = t
        out_t[i, n:] = t[-1] + h * np.arange(1, n_max - n + 1)
        out_x[i, :n] = x
        out_x[i, n:] = x[-1]
        out_m[i, :n] = 1.0
        if per_sample:
            fs = np.broadcast_to(f, (n,))
            out_f[i, :n] = fs
            out_f[i, n:] = fs[-1]
        else:
            out_f[i] = f
        if has_theta:
            out_th[i, :n] = th
            out_th[i, n:] = th[-1]
    out = dict(t=out_t, x=out_x, force=out_f, mask=out_m)
    if has_theta:
        out["theta"] = out_th
    return out


def _check_structure(pushes) -> list:
    """``pushes`` as a list of 3- or 4-tuples, else ValueError saying what a push
    must be (before any array is touched)."""
    if isinstance(pushes, str | bytes) or not isinstance(pushes, Iterable):
        raise ValueError(f"pushes must be a sequence of pushes, got "
                         f"{type(pushes).__name__}")
    pushes = list(pushes)
    if not pushes:
        raise ValueError("pushes is empty: give at least two (t, x, force) pushes")
    for i, push in enumerate(pushes):
        if (isinstance(push, str | bytes) or not isinstance(push, Sequence)
                or len(push) not in (3, 4)):
            what = type(push).__name__ + (f" of length {len(push)}"
                                          if isinstance(push, Sequence) else "")
            if hasattr(push, "shape"):
                what += f" of shape {tuple(push.shape)}"
            raise ValueError(
                f"pushes[{i}] must be a push: a (t, x, force) or (t, x, force, theta) "
                f"tuple of 1-D arrays (force may be a scalar), got {what}; pushes is "
                "a list of such tuples (one push alone: [(t, x, force)])")
    return pushes


_jitted_core = jax.jit(
    identify_friction_arrays, static_argnames=("n_iter",)
)


def identify_friction(pushes, *, pole_ratio=None, use_theta=True, n_iter=40,
                      min_travel=2e-3, max_force_spread=0.05, max_condition=1e4,
                      max_relative_rms=0.01, max_duration=None, min_samples=8,
                      time_rtol=1e-3) -> FrictionResult:
    """Identify ``[M+m, F_c, k]`` from constant-force pushes (Sec. 2.2, Eq. 5-14).

    Args:
      pushes: sequence of pushes, each ``(t, x, force)`` or ``(t, x, force, theta)``:
        ``t`` [s] uniform and increasing, ``x`` [m] cart position, ``force`` [N] a
        scalar or a per-sample array, ``theta`` [rad] the pole angle (optional; enables
        the pole correction). The cart must start at rest when the force starts
        (``t[0]``). At least two different forces are needed for Eq. (14).
      pole_ratio: None to estimate ``r = ml/(M+m)`` [m] per push in the corrected
        routes, or a prior value to fix it.
      use_theta: set False to ignore a recorded theta (paper's routes only).
      n_iter: Levenberg-Marquardt iterations (static).
      min_travel: a push that travels less [m] gets status NO_MOTION.
      max_force_spread: relative force spread above which a push is FORCE_NOT_CONSTANT.
      max_condition: condition number of Eq. (13) above which status is
        ILL_CONDITIONED.
      max_relative_rms: a push whose curve-fit RMS exceeds this fraction of its
        travel gets POOR_FIT and is left out of Eq. (14) (both routes).
      max_duration: use only the first ``max_duration`` seconds of each push (None:
        all of it).
      min_samples, time_rtol: Python-side checks (see `pad_pushes`).
    Returns:
      `FrictionResult` (concrete arrays). Check ``result.status`` (0 = ok) and the
      per-push ``push_status``; ``jaxpole.sysid.status_message`` explains a code.
    Raises:
      ValueError for malformed pushes (see `pad_pushes`).
    """
    pushes = _check_structure(pushes)
    if max_duration is not None:
        duration = st.check_number(max_duration, "max_duration", low=0.0,
                                   strict=True, unit="s")
        pushes = [_truncate(p, duration) for p in pushes]
    if pole_ratio is not None:
        pole_ratio = st.check_number(pole_ratio, "pole_ratio", low=0.0, unit="m")
    n_pushes = len(pushes)
    longest = max(np.size(p[0]) for p in pushes)
    arrays = pad_pushes(pushes, min_samples=min_samples, time_rtol=time_rtol,
                        length=_bucket(longest, SAMPLE_BUCKET))
    arrays = _pad_push_axis(arrays, _bucket(n_pushes, PUSH_BUCKET))
    theta = arrays.get("theta") if use_theta else None
    force, spread = _mean_force(arrays["force"], arrays["mask"])
    res = _jitted_core(arrays["t"], arrays["x"], force, arrays["mask"],
                       theta, pole_ratio=pole_ratio, n_iter=n_iter,
                       force_spread=spread,
                       min_travel=min_travel, max_force_spread=max_force_spread,
                       max_condition=max_condition, max_relative_rms=max_relative_rms)
    return _slice_pushes(res, n_pushes)


# Shapes are rounded up to these multiples (padding is masked out), so that data sets
# of similar size share one compiled function instead of recompiling per shape.
SAMPLE_BUCKET = 64
PUSH_BUCKET = 8


def _mean_force(force, mask):
    """Mean force and relative spread per push (NumPy), as the core computes them."""
    if force.ndim == 1:
        return force, np.zeros_like(force)
    n = np.maximum(mask.sum(axis=1), 1.0)
    mean = (force * mask).sum(axis=1) / n
    var = (mask * (force - mean[:, None]) ** 2).sum(axis=1) / n
    return mean, np.sqrt(var) / np.maximum(np.abs(mean), 1e-12)


def _bucket(n, multiple):
    return max(multiple, -(-int(n) // multiple) * multiple)


def _pad_push_axis(arrays, n_total):
    """Append phantom pushes (mask 0, unit force) up to ``n_total``."""
    P = arrays["t"].shape[0]
    extra = n_total - P
    if extra <= 0:
        return arrays
    out = {}
    for key, a in arrays.items():
        if key == "t":
            pad = np.repeat(a[:1], extra, axis=0)
        elif key == "force":
            pad = np.ones((extra,) + a.shape[1:])
        else:
            pad = np.zeros((extra,) + a.shape[1:])
        out[key] = np.concatenate([a, pad])
    return out


def _slice_pushes(res: FrictionResult, n: int) -> FrictionResult:
    def cut_route(r: FrictionRoute) -> FrictionRoute:
        return r.replace(params=r.params[:n], offset=r.offset[:n],
                         pole_ratio=r.pole_ratio[:n], rms=r.rms[:n],
                         push_status=r.push_status[:n])

    return res.replace(
        transfer_function=cut_route(res.transfer_function),
        curve_fit=cut_route(res.curve_fit),
        transfer_function_com=cut_route(res.transfer_function_com),
        curve_fit_com=cut_route(res.curve_fit_com),
        force=res.force[:n], force_spread=res.force_spread[:n],
        travel=res.travel[:n], n_samples=res.n_samples[:n],
        push_status=res.push_status[:n])


def _truncate(push, duration):
    t = np.asarray(push[0])
    if t.ndim != 1 or not t.size or t.dtype.kind not in "iuf":
        return push  # pad_pushes reports it
    keep = t - t[0] <= duration + 1e-9
    return tuple(np.asarray(p)[keep] if np.shape(p) == t.shape else p for p in push)
