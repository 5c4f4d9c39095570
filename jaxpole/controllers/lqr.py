"""LQR balancing (Sec. 3.2): linearisation of Eq. (34) from xi, and the Riccati gain.

The Riccati equation ``Q + A^T P + P A - P B R^-1 B^T P = 0`` gives ``K = R^-1 B^T
P``, ``u = -K X``. ``solver="control"`` (`lqr_gain`'s default): python-control's
``lqr`` with ``method="scipy"`` pinned; NumPy, concrete inputs. ``solver="jax"``
(`lqr_gain_jax`, `solve_care`): jittable, vmappable, differentiable; a scaled
matrix-sign iteration on the Hamiltonian polished by Newton-Kleinman steps, the last
with P held constant (``stop_gradient``), so its gradient is the implicit-function
gradient of the solution.

Checks (concrete inputs; ValueError naming the argument): ``Q`` symmetric PSD ``(4,
4)``; ``R`` > 0 (scalar, ``(1,)``, ``(1, 1)``); ``xi = [M+m, ml, J+ml^2]`` ``(3,)``
(``(..., 3)`` for JAX) with ``M+m > 0``, ``ml > 0`` (else not stabilisable) and
``(J+ml^2)(M+m) - (ml)^2 > 0``."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxpole.controller import Controller
from jaxpole.dynamics import wrap_angle

PAPER_Q = (20.0, 5.0, 100.0, 50.0)  # diag of Q, Sec. 5.2
PAPER_R = 1.0
SOLVERS = ("control", "jax")
_SIGN_ITERS = 40
_KLEINMAN_ITERS = 3


def _concrete(x) -> bool:
    return not any(isinstance(v, jax.core.Tracer) for v in jax.tree_util.tree_leaves(x))


def check_xi(xi, *, batched: bool = False, name: str = "xi") -> None:
    """ValueError unless ``xi`` describes a stabilisable cart-pole (concrete only).

    ``batched``: allow shape ``(..., 3)`` instead of exactly ``(3,)``.
    """
    shape = np.shape(xi)
    if (shape[-1:] != (3,)) or (not batched and len(shape) != 1):
        want = "(..., 3)" if batched else "(3,)"
        raise ValueError(
            f"{name} must have shape {want} = [M+m, ml, J+ml^2], got shape {shape}"
        )
    if not _concrete(xi):
        return
    v = np.asarray(xi, dtype=float).reshape(-1, 3)
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} = {v.tolist()} must be finite")
    if np.any(v[:, 0] <= 0) or np.any(v[:, 2] <= 0):
        raise ValueError(
            f"{name} = {v.tolist()} is invalid: M+m (xi[0]) and J+ml^2 (xi[2]) must "
            "be > 0"
        )
    if np.any(v[:, 1] <= 0):
        raise ValueError(
            f"{name} = {v.tolist()} is not stabilisable: ml (xi[1]) must be > 0; with "
            "ml <= 0 the force does not act on the pole (last row of B is -ml/Xi)"
        )
    big_xi = v[:, 2] * v[:, 0] - v[:, 1] ** 2
    if np.any(big_xi <= 0):
        raise ValueError(
            f"{name} = {v.tolist()} is invalid: Xi = (J+ml^2)(M+m) - (ml)^2 must be "
            f"> 0 (mass matrix positive definite), got {big_xi.tolist()}"
        )


def check_gravity(gravity) -> None:
    if _concrete(gravity):
        g = np.asarray(gravity, dtype=float)
        if not np.all(np.isfinite(g)) or np.any(g <= 0):
            raise ValueError(f"gravity = {g.tolist()} must be finite and > 0 m/s^2")


def _weights(Q, R):
    """Defaults, shapes and definiteness of the LQR weights -> (Q (4,4), R (1,1))."""
    Q = jnp.diag(jnp.asarray(PAPER_Q)) if Q is None else jnp.asarray(Q, dtype=float)
    R = jnp.asarray(PAPER_R if R is None else R, dtype=float)
    if Q.shape != (4, 4):
        raise ValueError(f"Q must have shape (4, 4), got {Q.shape}")
    if R.shape not in ((), (1,), (1, 1)):
        raise ValueError(f"R must be a scalar or of shape (1, 1), got {R.shape}")
    R = R.reshape(1, 1)
    if _concrete((Q, R)):
        q = np.asarray(Q)
        if not np.all(np.isfinite(q)) or not np.allclose(q, q.T, rtol=1e-9, atol=1e-12):
            raise ValueError(f"Q = {q.tolist()} must be finite and symmetric")
        eig = np.linalg.eigvalsh(q)
        if eig.min() < -1e-10 * max(1.0, abs(eig).max()):
            raise ValueError(
                f"Q must be positive semi-definite; its eigenvalues are {eig.tolist()}"
            )
        r = float(np.asarray(R)[0, 0])
        if not (np.isfinite(r) and r > 0):
            raise ValueError(f"R = {r!r} must be positive definite (a finite R > 0)")
    return Q, R


def linearize(xi, gravity=9.81):
    """A, B of the upright linearisation, Eq. (34).

    Args:
      xi: ``[M+m, ml, J+ml^2]`` [kg, kg m, kg m^2], shape ``(3,)`` (vmap for a batch).
      gravity: g [m/s^2].
    Returns:
      ``A`` ``(4, 4)`` and ``B`` ``(4, 1)`` for ``X = [x, x_d, th, th_d]``:
      ``A[1,2] = -(ml)^2 g / Xi``, ``A[3,2] = (M+m) ml g / Xi``, ``B = [0, (J+ml^2)/Xi,
      0, -ml/Xi]``, ``Xi = (J+ml^2)(M+m) - (ml)^2``. Pure; jit/vmap/grad.
    """
    xi = jnp.asarray(xi, dtype=float)
    a, b, d = xi[0], xi[1], xi[2]
    big_xi = d * a - b * b
    z = jnp.zeros_like(a)
    one = jnp.ones_like(a)
    A = jnp.stack([
        jnp.stack([z, one, z, z]),
        jnp.stack([z, z, -b * b * gravity / big_xi, z]),
        jnp.stack([z, z, z, one]),
        jnp.stack([z, z, a * b * gravity / big_xi, z]),
    ])
    B = jnp.stack([z, d / big_xi, z, -b / big_xi]).reshape(4, 1)
    return A, B


# ---------------------------------------------------------------------------------
# Pure-JAX Riccati solver
# ---------------------------------------------------------------------------------


def _matrix_sign(H, iters):
    n = H.shape[0]

    def body(_, Z):
        # determinant scaling |det Z|^(-1/n) (Byers), via slogdet for robustness
        _, logdet = jnp.linalg.slogdet(Z)
        c = jnp.exp(-logdet / n)
        cz = c * Z
        return 0.5 * (cz + jnp.linalg.inv(cz))

    return jax.lax.fori_loop(0, iters, body, H)


def _lyapunov(Ac, C):
    """Solve ``Ac^T P + P Ac + C = 0`` through the Kronecker form (n^2 unknowns)."""
    n = Ac.shape[0]
    eye = jnp.eye(n, dtype=Ac.dtype)
    # vec(Ac^T P + P Ac) = (I kron Ac^T + Ac^T kron I) vec(P) (column-major vec)
    L = jnp.kron(eye, Ac.T) + jnp.kron(Ac.T, eye)
    p = jnp.linalg.solve(L, -C.T.reshape(-1))
    P = p.reshape(n, n).T
    return 0.5 * (P + P.T)


def _kleinman(A, B, Q, Rinv, P):
    K = Rinv @ B.T @ P
    Ac = A - B @ K
    return _lyapunov(Ac, Q + K.T @ jnp.linalg.inv(Rinv) @ K)


@functools.partial(jax.jit, static_argnames=("sign_iters", "kleinman_iters"))
def solve_care(A, B, Q, R, *, sign_iters: int = _SIGN_ITERS,
               kleinman_iters: int = _KLEINMAN_ITERS):
    """Stabilising solution P of ``Q + A^T P + P A - P B R^-1 B^T P = 0`` (pure JAX).

    Args:
      A ``(n, n)``, B ``(n, m)``, Q ``(n, n)`` PSD, R ``(m, m)`` PD (no checks here;
        use `lqr_gain` for the checked entry point). sign_iters, kleinman_iters: static.
    Returns:
      P ``(n, n)``, symmetric. Non-finite entries signal failure (e.g. a model that is
      not stabilisable, or (Q, A) not detectable). Jittable, vmappable (batch at the
      call site), differentiable (implicit gradient, see the module docstring).
    Accuracy: about 1e-12 relative in float64; about 1e-5 in float32.
    """
    A, B, Q, R = (jnp.asarray(v, dtype=float) for v in (A, B, Q, R))
    n = A.shape[0]
    Rinv = jnp.linalg.inv(R)
    Ag, Bg, Qg, Rinvg = jax.lax.stop_gradient((A, B, Q, Rinv))
    G = Bg @ Rinvg @ Bg.T
    H = jnp.block([[Ag, -G], [-Qg, -Ag.T]])
    W = _matrix_sign(H, sign_iters)
    eye = jnp.eye(n, dtype=A.dtype)
    lhs = jnp.concatenate([W[:n, n:], W[n:, n:] + eye], axis=0)
    rhs = -jnp.concatenate([W[:n, :n] + eye, W[n:, :n]], axis=0)
    P = jnp.linalg.lstsq(lhs, rhs)[0]
    P = 0.5 * (P + P.T)
    P = jax.lax.fori_loop(
        0, kleinman_iters, lambda _, p: _kleinman(Ag, Bg, Qg, Rinvg, p), P
    )
    # One differentiable Newton-Kleinman step from the converged (constant) P.
    return _kleinman(A, B, Q, Rinv, jax.lax.stop_gradient(P))


def valid_problem(xi, Q, R, gravity) -> jax.Array:
    """Traceable form of the checks of `check_xi`, `check_gravity` and `_weights`:
    True when ``xi`` ``(3,)`` is a stabilisable cart-pole (finite, ``M+m``, ``ml``,
    ``J+ml^2`` and ``Xi`` > 0), ``g > 0``, ``Q`` ``(4, 4)`` symmetric PSD and
    ``R`` ``(1, 1)`` > 0, all finite. Tolerances scale with the dtype's epsilon."""
    xi, Q, R, gravity = jax.lax.stop_gradient(
        tuple(jnp.asarray(v, dtype=float) for v in (xi, Q, R, gravity)))
    eps = jnp.finfo(Q.dtype).eps
    big_xi = xi[2] * xi[0] - xi[1] ** 2
    ok_xi = jnp.all(jnp.isfinite(xi)) & jnp.all(xi > 0) & (big_xi > 0)
    ok_g = jnp.isfinite(gravity) & (gravity > 0)
    finite_q = jnp.all(jnp.isfinite(Q))
    q = jnp.where(finite_q, Q, 0.0)
    scale = jnp.maximum(1.0, jnp.max(jnp.abs(q)))
    tol = jnp.maximum(1e-10, 100 * eps) * scale
    symmetric = jnp.all(jnp.abs(q - q.T) <= tol)
    psd = jnp.min(jnp.linalg.eigvalsh(0.5 * (q + q.T))) >= -tol
    ok_r = jnp.all(jnp.isfinite(R)) & (R.reshape(-1)[0] > 0)
    return ok_xi & ok_g & finite_q & symmetric & psd & ok_r


def _gain_jax(xi, Q, R, gravity):
    A, B = linearize(xi, gravity)
    P = solve_care(A, B, Q, R)
    K = (jnp.linalg.inv(R) @ B.T @ P).reshape(4)
    # under jit the Python-side checks are skipped: an invalid problem gives NaN,
    # never a plausible gain
    return jnp.where(valid_problem(xi, Q, R, gravity), K, jnp.nan)


@jax.jit
def _gain_jax_batch(flat_xi, Q, R, gravity):
    return jax.vmap(lambda v: _gain_jax(v, Q, R, gravity))(flat_xi)


def lqr_gain_jax(xi, Q=None, R=None, gravity=9.81):
    """Pure-JAX LQR gain K for the linearisation of Eq. (34); ``u = -K X``.

    Args:
      xi: ``(..., 3)`` identified ``[M+m, ml, J+ml^2]``; a leading batch gives a batch
        of gains ``(..., 4)``.
      Q: ``(4, 4)`` PSD state weight (default ``diag(20, 5, 100, 50)``); R: input
        weight > 0 (default 1). gravity: g [m/s^2] (scalar).
    Returns:
      K ``(..., 4)``. Jittable, vmappable, differentiable in xi, Q, R and gravity.
      Concrete inputs are checked first (ValueError naming the argument); traced
      ones cannot be, so a gain whose problem is invalid (`valid_problem`: Q not
      PSD, R <= 0, xi not a stabilisable cart-pole, g <= 0, non-finite) is NaN.
    """
    check_xi(xi, batched=True)
    check_gravity(gravity)
    Q, R = _weights(Q, R)
    xi = jnp.asarray(xi, dtype=float)
    batch = xi.shape[:-1]
    flat = xi.reshape(-1, 3)
    K = _gain_jax_batch(flat, Q, R, jnp.asarray(gravity, dtype=flat.dtype))
    return K.reshape(batch + (4,))


def lqr_gain(xi, Q=None, R=None, gravity=9.81, *, solver: str = "control"):
    """LQR gain K ``(4,)`` (``u = -K X``) for the linearisation of Eq. (34) at xi.

    Args:
      xi: ``[M+m, ml, J+ml^2]`` [kg, kg m, kg m^2] ``(3,)``; ``(B, 3)`` -> ``(B, 4)``.
      Q: ``(4, 4)`` symmetric PSD (``diag(20, 5, 100, 50)``); R: > 0 (1).
      gravity: g [m/s^2]; the paper's K = [-4.4721, -6.3036, -49.6229, -10.8670] is the
        nominal plant's (xi = [1.18, 0.0264, 0.007744]) at g = 9.8.
      solver: ``"control"`` (python-control, NumPy, concrete inputs) or ``"jax"``
        (`lqr_gain_jax`: jit/vmap/grad).
    Raises:
      ValueError naming ``xi``, ``Q``, ``R``, ``gravity`` or ``solver``."""
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
    if solver == "jax":
        return lqr_gain_jax(xi, Q, R, gravity)
    if not _concrete((xi, Q, R, gravity)):
        raise ValueError(
            'lqr_gain(solver="control") needs concrete inputs; under jit/vmap/grad '
            'use solver="jax"'
        )
    check_xi(xi, batched=True)
    check_gravity(gravity)
    Q, R = _weights(Q, R)
    import control  # local: python-control is only needed on this path

    xi_np = np.asarray(xi, dtype=float)
    flat = xi_np.reshape(-1, 3)
    out = []
    for v in flat:
        A, B = _linearize_np(v, float(gravity))
        K, _, _ = control.lqr(A, B, np.asarray(Q, float), np.asarray(R, float),
                              method="scipy")
        out.append(np.asarray(K, dtype=float).reshape(4))
    return np.stack(out).reshape(xi_np.shape[:-1] + (4,))


def _linearize_np(xi, gravity):
    """Eq. (34) in float64 NumPy (the python-control path)."""
    a, b, d = (float(v) for v in np.asarray(xi, dtype=float))
    big_xi = d * a - b * b
    A = np.zeros((4, 4))
    A[0, 1] = A[2, 3] = 1.0
    A[1, 2] = -b * b * gravity / big_xi
    A[3, 2] = a * b * gravity / big_xi
    B = np.array([[0.0], [d / big_xi], [0.0], [-b / big_xi]])
    return A, B


def closed_loop_eigenvalues(xi, K, gravity=9.81):
    """Eigenvalues of ``A - B K`` for the linearisation at xi (NumPy; for checks)."""
    A, B = _linearize_np(xi, float(gravity))
    return np.linalg.eigvals(A - B @ np.asarray(K, dtype=float).reshape(1, 4))


# ---------------------------------------------------------------------------------
# The balance controller
# ---------------------------------------------------------------------------------


def _no_state(data, key):
    del data, key
    return ()


def _lqr_act(gain, ctrl_state, obs, key):
    del key
    state = jnp.stack([obs[0], obs[1], wrap_angle(obs[2]), obs[3]])
    return -jnp.dot(gain, state), ctrl_state


def make_lqr(gain, *, period: float | None = None) -> Controller:
    """Balance controller ``u = -K [x, x_d, wrap(th), th_d]`` (Sec. 3.2).

    Unlike `jaxpole.controllers.base.make_linear_feedback`, the pole angle is wrapped
    to ``[-pi, pi)`` first, so ``th`` and ``th - 2 pi`` command the same force.

    Args:
      gain: K ``(4,)`` (e.g. from `lqr_gain`); ``(B, 4)`` is a batch of controllers.
      period: sample period [s] or None.
    """
    gain = jnp.asarray(gain, dtype=float)
    if gain.shape[-1:] != (4,):
        raise ValueError(f"gain must have shape (4,), got {gain.shape}")
    if _concrete(gain) and not np.all(np.isfinite(np.asarray(gain))):
        raise ValueError(f"gain = {np.asarray(gain).tolist()} must be finite")
    return Controller(data=gain, init_fn=_no_state, act_fn=_lqr_act, period=period,
                      name="lqr")
