"""Model-predictive control through the differentiable model: swing-up and balance.

At every sample (``period``, 0.02 s) the controller plans ``horizon`` piecewise-constant
forces of ``plan_dt`` (= ``period`` by default) on its internal model (`CartPoleParams`,
the smooth Coulomb term of `jaxpole.dynamics` with ``smoothing``, RK4 with ``substeps``)
from the measured state, applies the first one and keeps the plan, shifted by one
sample, as the next sample's warm start (`MPCState.plan`).

The cost of a plan ``u_0..u_{N-1}`` from ``s_0`` (``h = plan_dt``, ``s_{k+1} =
f(s_k, u_k)`` one model step):

    J = sum_k h [ z_k^T diag(q) z_k + r u_k^2 + w_e e_k^2 + w_rail rail(s_k) ]
        + z_N^T P z_N + w_E e_N^2 + w_rail T rail(s_N)

with ``z = [x, x_dot, 2 sin(theta / 2), theta_dot]`` (so ``|z_2|^2 = 2 (1 - cos
theta)``: smooth, periodic, ``theta^2`` near upright), ``P`` the continuous-time
Riccati solution of the upright linearisation (Eq. 34) for the same ``q``, ``r``
(`jaxpole.controllers.lqr.solve_care`, `terminal_weight`) times ``terminal_scale``,
``E_p`` the
pseudo-energy of Eq. (28) as ``e = E_p / (2 mgl)`` (0 upright at rest, -1 hanging),
which makes a short horizon pump energy towards upright, ``T = horizon plan_dt``, and
``rail(s) = relu(|x| - (L - rail_margin))^2`` the rail penalty (``L`` the model's
``rail_half_length``). Forces are bounded to ``+- force_limit`` (the model's, by
default) inside the plan; ``w_e`` is ``energy_rate``, ``w_E`` ``energy_weight``.

That is the swing-up cost. A sample whose measured angle is within ``balance_angle``
of upright plans on the balance cost instead (`select_cost`): running weights
``balance_q`` (default the paper's LQR weights of Sec. 5.2, `PAPER_Q`), terminal
weight ``balance_terminal`` (default the Riccati solution for them) and no energy
terms, so near upright the plan is the paper's LQR problem with the force bound and
the rail penalty added. The swing-up cost's light angle weight lets the pole wander
more than the 0.1 rad the study's success allows once noise enters; the LQR weights
on the whole swing forbid the swing-up (measured in ``docs/mpc.md``). The
choice reads the sample's state, not the plan's, so one plan has one cost.

The pole's length is the model error that matters most at the catch (a wrong length
makes the pole arrive with the wrong energy), so by default (static ``adapt=True``) the
controller estimates it online from its own measurements: the pole row of Eq. (4),
``th_dd = c (g sin th - cos th x_dd)`` with ``c = ml / (J + ml^2)``, is one linear
regression ``y = c phi`` whose samples are the finite differences of the measured
velocities between two samples (`pole_regression`); the sums ``sum phi y``,
``sum phi^2`` (started with ``pole_prior`` samples of the model's own ``c``) live in
the controller state, and each plan uses the model with its pole scaled to the
estimate (`pole_scale`, `scaled_model`: ``l -> s l``, ``J -> s^2 J``).

Two solvers (static ``method``), each a fixed number of ``iterations`` per sample (no
data-dependent loops, so a batch vectorises):

* ``"ilqr"`` (default): iterative LQR (Li and Todorov 2004) with the box constraint of
  a scalar control handled as in box-DDP (Tassa, Mansard and Todorov 2014: a clamped
  step has no feedback), the dynamics linearised by ``jax.jacfwd`` of one whole
  model step (`jaxpole.integrate.advance`) at each point of the plan and the cost's
  derivatives by ``jax.grad`` / ``jax.hessian`` (no hand-derived Jacobians); a
  line search over the fixed step sizes `LINE_SEARCH` (and 0: the nominal plan)
  keeps the best, so the cost never increases.
* ``"gradient"``: projected gradient steps on the shooting objective ``J(u)``
  (``jax.grad`` back through the rollout), each with the same line search, the step
  scaled by ``1 / (2 r h + curvature of the force on the terminal cost)``. At the
  same iteration count it costs about as much per sample as iLQR but converges far
  less per iteration (no second-order information, no feedback in the rollout),
  and succeeds on far fewer plants; iLQR is the default for that reason.

Near upright with a long horizon, no active constraint and no rail term, the
converged iLQR plan's first force is the discrete-time LQR law of the linearised
model, which tends to the continuous-time gain ``-K X`` of `jaxpole.controllers.lqr`
as ``plan_dt -> 0``. The first sample's plan is a sine of ``init_amplitude`` at the
pole's natural frequency (it breaks the symmetry of the hanging rest state, where
the cost's gradient vanishes); the controller is built for the swing-up from
hanging.

Everything numeric is data: the model, ``q``, ``r``, ``P``, the weights, the
smoothing and the force limit are pytree leaves (`MPCData`), so new values reuse the
compiled program; ``horizon``, ``iterations``, ``method``, ``substeps``, ``period`` and
``plan_dt`` are static. Data built under a trace cannot be checked in Python: if they
are invalid (`valid_data`) the controller commands NaN (failure ``nonfinite`` in
`jaxpole.evaluate`).

Batches: every operation of the solver is elementwise on the batch (states as
tuples of four arrays, the 4x4 products written out), so ``jax.vmap`` over plants
vectorises; one plant's step and a batch's are timed by ``benchmarks/bench_mpc.py``,
success on Table 3 plants by ``eval/mpc_score.py``.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxpole.controller import Controller
from jaxpole.controllers.lqr import PAPER_Q, PAPER_R, linearize, solve_care
from jaxpole.dynamics import sincos, wrap_angle
from jaxpole.integrate import advance
from jaxpole.params import CartPoleParams, is_valid
from jaxpole.params import xi as xi_of

METHODS = ("ilqr", "gradient")
LINE_SEARCH = (1.0, 0.5, 0.25, 0.1)  # step sizes tried per iteration (0 always kept)
DEFAULT_Q = (20.0, 5.0, 10.0, 1.0)  # running weights on z
DEFAULT_HORIZON = 40  # plan steps (0.8 s at 0.02 s)
DEFAULT_ITERATIONS = 3
DEFAULT_PERIOD = 0.02  # [s]
DEFAULT_SMOOTHING = 0.05  # [m/s], the plan model's Coulomb tanh scale
DEFAULT_ENERGY_WEIGHT = 400.0
DEFAULT_ENERGY_RATE = 200.0  # [1/s]
DEFAULT_RAIL_WEIGHT = 2.0e4  # [1/(m^2 s)]
DEFAULT_RAIL_MARGIN = 0.15  # [m]: the penalty starts 5 cm from the centre
DEFAULT_POLE_PRIOR = 5.0
DEFAULT_INIT_AMPLITUDE = 2.0  # [N], first plan: a sine at the pole's frequency
DEFAULT_BALANCE_Q = PAPER_Q  # the balance cost's running weights: the paper's LQR
DEFAULT_BALANCE_ANGLE = 0.2  # [rad]
_QUU_MIN = 1e-6
_UNROLL = 1


@struct.dataclass
class MPCData:
    """Data of an MPC controller (every field a pytree leaf; batch them together).

    Attributes:
      model: the internal model, `CartPoleParams` (scalar leaves).
      q: ``(4,)`` running weights on ``z = [x, x_d, 2 sin(th/2), th_d]`` [per s].
      r: running force weight [1/(N^2 s)], > 0.
      terminal: ``(4, 4)`` terminal weight P on ``z_N`` (symmetric PSD).
      energy_weight: w_E, terminal weight on ``(E_p / 2mgl)^2``, >= 0.
      energy_rate: running weight on ``(E_p / 2mgl)^2`` [per s], >= 0.
      rail_weight: w_rail, running rail penalty [1/(m^2 s)], >= 0 (the terminal one
        is ``rail_weight * plan_dt * horizon``).
      rail_margin: [m] the penalty starts at ``|x| = L - rail_margin`` (>= 0, < L).
      smoothing: [m/s] scale of the model's Coulomb tanh, > 0.
      force_limit: [N] bound of the planned forces, > 0.
      init_amplitude: [N] amplitude of the first plan (a sine at the pole's natural
        frequency), which breaks the symmetry of the hanging rest state.
      pole_prior: weight (>= 0, in samples of unit regressor) of the model's own
        pole length in the online estimate (`pole_scale`; ``adapt=True`` only).
      balance_q: ``(4,)`` running weights on ``z`` of the balance cost [per s].
      balance_terminal: ``(4, 4)`` terminal weight of the balance cost.
      balance_angle: [rad] the balance cost plans the samples whose measured angle
        is within this of upright (`select_cost`); >= 0 (0: never).
    """

    model: CartPoleParams
    q: jax.Array
    r: jax.Array
    terminal: jax.Array
    energy_weight: jax.Array
    energy_rate: jax.Array
    rail_weight: jax.Array
    rail_margin: jax.Array
    smoothing: jax.Array
    force_limit: jax.Array
    init_amplitude: jax.Array
    pole_prior: jax.Array
    balance_q: jax.Array
    balance_terminal: jax.Array
    balance_angle: jax.Array


@struct.dataclass
class MPCState:
    """Controller state.

    Attributes:
      plan: ``(horizon,)`` [N], the warm start of the next sample (the last plan
        shifted by one sample, its last force repeated).
      last_obs: ``(4,)`` the previous sample's measurement.
      started: bool, False before the first sample.
      pole_stats: ``(2,)`` the pole-length estimate's sums ``[sum phi y, sum phi^2]``
        (`pole_scale`), prior included.
    """

    plan: jax.Array
    last_obs: jax.Array
    started: jax.Array
    pole_stats: jax.Array


# ---------------------------------------------------------------------------------
# checks
# ---------------------------------------------------------------------------------


def _concrete(tree) -> bool:
    return not any(isinstance(v, jax.core.Tracer)
                   for v in jax.tree_util.tree_leaves(tree))


def _check_scalar(name, value, *, positive=False):
    if not _concrete(value):
        return
    v = np.asarray(value, dtype=float)
    if v.shape != ():
        raise ValueError(f"make_mpc: {name} must be a scalar, got shape {v.shape}")
    ok = np.isfinite(v) and (v > 0 if positive else v >= 0)
    if not ok:
        rule = "> 0" if positive else ">= 0"
        raise ValueError(f"make_mpc: {name} = {float(v)!r} must be finite and {rule}")


def valid_data(data: MPCData) -> jax.Array:
    """Traceable form of `make_mpc`'s checks on one controller's data: the model a
    physical plant (`jaxpole.params.is_valid`) with ``ml`` > 0, ``q`` finite >= 0,
    ``r``, ``smoothing``, ``force_limit`` finite > 0, ``terminal`` finite and
    symmetric, the weights finite >= 0, ``0 <= rail_margin < L``."""
    d = jax.tree_util.tree_map(lambda v: jnp.asarray(v, float), data)
    ok = is_valid(d.model)
    ok = ok & jnp.all(jnp.isfinite(d.q)) & jnp.all(d.q >= 0)
    for v in (d.r, d.smoothing, d.force_limit):
        ok = ok & jnp.isfinite(v) & (v > 0)
    ok = ok & jnp.all(jnp.isfinite(d.balance_q)) & jnp.all(d.balance_q >= 0)
    for v in (d.pole_prior, d.energy_weight, d.energy_rate, d.rail_weight,
              d.rail_margin, d.init_amplitude, d.balance_angle):
        ok = ok & jnp.isfinite(v) & (v >= 0)
    ok = ok & (d.rail_margin < d.model.rail_half_length)
    for p in (d.terminal, d.balance_terminal):
        finite = jnp.all(jnp.isfinite(p))
        p0 = jnp.where(finite, p, 0.0)
        tol = 1e-5 * jnp.maximum(1.0, jnp.max(jnp.abs(p0)))
        ok = ok & finite & jnp.all(jnp.abs(p0 - p0.T) <= tol)
    return ok


def _check_data(data: MPCData) -> None:
    """ValueError naming the field for concrete invalid data (make_mpc's checks)."""
    if not _concrete(data.model):
        return
    try:
        data.model.validate()
    except ValueError as err:
        raise ValueError(f"make_mpc: model is invalid: {err}") from err
    for name in ("q", "balance_q"):
        value = getattr(data, name)
        q = np.asarray(value, dtype=float) if _concrete(value) else None
        if q is not None and (q.shape != (4,) or not np.all(np.isfinite(q))
                              or np.any(q < 0)):
            raise ValueError(
                f"make_mpc: {name} = {q.tolist()} must be 4 finite weights >= 0 on "
                "[x, x_dot, 2 sin(theta/2), theta_dot]")
    _check_scalar("r", data.r, positive=True)
    _check_scalar("smoothing", data.smoothing, positive=True)
    _check_scalar("force_limit", data.force_limit, positive=True)
    _check_scalar("energy_weight", data.energy_weight)
    _check_scalar("energy_rate", data.energy_rate)
    _check_scalar("rail_weight", data.rail_weight)
    _check_scalar("rail_margin", data.rail_margin)
    _check_scalar("init_amplitude", data.init_amplitude)
    _check_scalar("pole_prior", data.pole_prior)
    _check_scalar("balance_angle", data.balance_angle)
    if _concrete((data.rail_margin, data.model)) and not (
            float(data.rail_margin) < float(data.model.rail_half_length)):
        raise ValueError(
            f"make_mpc: rail_margin = {float(data.rail_margin)!r} m must be below the "
            f"model's rail_half_length = {float(data.model.rail_half_length)!r} m")
    for name in ("terminal", "balance_terminal"):
        value = getattr(data, name)
        if not _concrete(value):
            continue
        p = np.asarray(value, dtype=float)
        if (p.shape != (4, 4) or not np.all(np.isfinite(p))
                or not np.allclose(p, p.T, rtol=1e-5, atol=1e-8)):
            raise ValueError(
                f"make_mpc: {name} = {p.tolist()} must be a finite symmetric (4, 4) "
                "matrix (the default is the LQR cost-to-go: is the model "
                "stabilisable?)")


# ---------------------------------------------------------------------------------
# the plan's model and cost
# ---------------------------------------------------------------------------------
#
# Inside the solver a state is a tuple of four arrays (x, x_dot, theta, theta_dot),
# a 4x4 matrix a tuple of four rows of four and every product is written out as
# scalar arithmetic: under vmap over plants (and over the horizon, for the
# derivatives) every operation is then elementwise on the batch, which XLA's CPU
# backend fuses and vectorises; stacked (4,) states and batched 4x4 ``dot_general``s
# (or the concatenates that ``jax.jacfwd`` of a stacked state builds) it does not.


@dataclasses.dataclass(frozen=True)
class _Settings:
    """Static settings of one MPC (hashable: equal settings share compilations)."""

    horizon: int
    iterations: int
    method: str
    plan_dt: float
    substeps: int
    shift: int
    adapt: bool = False


def _model_step(data: MPCData, s, u, cfg: _Settings):
    """One model step of ``plan_dt`` (tuple state in, tuple state out)."""
    return advance(data.model, tuple(s), u, cfg.plan_dt, method="rk4",
                   substeps=cfg.substeps, friction="smooth",
                   smoothing=data.smoothing)


def _rail(data: MPCData, s):
    soft = data.model.rail_half_length - data.rail_margin
    return jnp.maximum(jnp.abs(s[0]) - soft, 0.0) ** 2


def _energy_and_z2(data: MPCData, s):
    """``(E_p / 2mgl, 2 sin(theta / 2))`` (Eq. 28; `jaxpole.dynamics.pseudo_energy`)."""
    model = data.model
    m, l = model.pole_mass, model.pole_com
    sin_h, cos_h = sincos(0.5 * s[2])
    cos_t = 1.0 - 2.0 * sin_h * sin_h
    delta = model.pole_inertia + m * l * l - (m * l * cos_t) ** 2 / (
        model.cart_mass + m)
    mgl = m * model.gravity * l
    e = (0.5 * delta * s[3] * s[3] + mgl * (cos_t - 1.0)) / (2.0 * mgl)
    return e, 2.0 * sin_h


def _z(data: MPCData, s):
    e, z2 = _energy_and_z2(data, s)
    return (s[0], s[1], z2, s[3]), e


def _stage_cost(data: MPCData, s, u, h):
    z, e = _z(data, s)
    q = data.q
    zq = sum(q[i] * z[i] * z[i] for i in range(4))
    return h * (zq + data.r * u * u + data.energy_rate * e * e
                + data.rail_weight * _rail(data, s))


def _terminal_cost(data: MPCData, s, cfg: _Settings):
    z, e = _z(data, s)
    p = data.terminal
    zpz = sum(p[i, j] * z[i] * z[j] for i in range(4) for j in range(4))
    t = cfg.plan_dt * cfg.horizon
    return zpz + data.energy_weight * e * e + data.rail_weight * t * _rail(data, s)


def _as_tuple(s):
    return tuple(s[..., i] for i in range(4))


def _rollout(data: MPCData, s0, plan, cfg: _Settings):
    """Open-loop rollout of ``plan`` (bounded) from the tuple ``s0``: states (a tuple
    of four ``(N+1,)``), forces ``(N,)``, cost."""
    lim = data.force_limit
    h = jnp.asarray(cfg.plan_dt, plan.dtype)

    def body(s, u):
        u = jnp.clip(u, -lim, lim)
        return _model_step(data, s, u, cfg), (s, u, _stage_cost(data, s, u, h))

    s_n, (states, forces, costs) = jax.lax.scan(body, tuple(s0), plan,
                                                unroll=_UNROLL)
    states = tuple(jnp.concatenate([a, b[None]]) for a, b in zip(states, s_n,
                                                                  strict=True))
    return states, forces, jnp.sum(costs) + _terminal_cost(data, s_n, cfg)


def plan_cost(data: MPCData, state0, plan, *, horizon: int, plan_dt: float,
              substeps: int = 1):
    """The cost J (module docstring) of ``plan`` ``(horizon,)`` [N] from ``state0``
    ``(4,)`` on the model of ``data``. Pure; jit/vmap/grad."""
    cfg = _Settings(horizon=horizon, iterations=0, method="ilqr",
                    plan_dt=float(plan_dt), substeps=substeps, shift=1)
    s0 = _as_tuple(jnp.asarray(state0, float))
    return _rollout(data, s0, jnp.asarray(plan, float), cfg)[2]


# ---------------------------------------------------------------------------------
# solvers
# ---------------------------------------------------------------------------------


def _derivatives(data, states, forces, cfg):
    """The model's Jacobians (``jax.jacfwd`` of one whole step) and the stage cost's
    gradient and Hessian (``jax.grad`` / ``jax.hessian``) at every point of the plan,
    and the terminal cost's at its end: nested tuples of ``(N,)`` arrays."""
    h = jnp.asarray(cfg.plan_dt, forces.dtype)
    xs = tuple(a[:-1] for a in states)
    xn = tuple(a[-1] for a in states)

    def f(s, u):
        return _model_step(data, s, u, cfg)

    def lc(s, u):
        return _stage_cost(data, s, u, h)

    def tc(s):
        return _terminal_cost(data, s, cfg)

    def at_point(s, u):
        jac = jax.jacfwd(f, argnums=(0, 1))(s, u)  # jac[i] = (d f_i/d s, d f_i/d u)
        grad = jax.grad(lc, argnums=(0, 1))(s, u)
        hess = jax.hessian(lc, argnums=(0, 1))(s, u)
        return jac, grad, hess

    jac, (l_s, l_u), hess = jax.vmap(at_point)(xs, forces)
    a_mat = tuple(jac[i][0] for i in range(4))  # a_mat[i][j] = d f_i / d s_j
    b_vec = tuple(jac[i][1] for i in range(4))
    # hess[0][i] = (d^2 l / ds_i ds, d^2 l / ds_i du), hess[1][1] = d^2 l / du^2
    l_ss = tuple(hess[0][i][0] for i in range(4))
    l_su = tuple(hess[0][i][1] for i in range(4))
    l_uu = hess[1][1]
    v_s = jax.grad(tc)(xn)
    v_ss = jax.hessian(tc)(xn)
    return (a_mat, b_vec, l_s, l_u, l_ss, l_su, l_uu), (v_s, v_ss)


_R4 = range(4)


def _backward(data, states, forces, cfg):
    """iLQR backward pass: feed-forward steps ``k`` ``(N,)`` and gains ``K`` (a tuple
    of four ``(N,)``; box-DDP clamping for the scalar force)."""
    lim = data.force_limit
    stage, terminal = _derivatives(data, states, forces, cfg)

    def body(carry, inp):
        v_s, v_ss = carry
        a, b, ls, lu, lss, lsu, luu, u = inp
        q_s = tuple(ls[j] + sum(a[i][j] * v_s[i] for i in _R4) for j in _R4)
        q_u = lu + sum(b[i] * v_s[i] for i in _R4)
        vb = tuple(sum(v_ss[i][j] * b[j] for j in _R4) for i in _R4)
        va = tuple(tuple(sum(v_ss[i][k] * a[k][j] for k in _R4) for j in _R4)
                   for i in _R4)
        q_ss = tuple(tuple(lss[i][j] + sum(a[k][i] * va[k][j] for k in _R4)
                           for j in _R4) for i in _R4)
        q_uu = jnp.maximum(luu + sum(b[i] * vb[i] for i in _R4), _QUU_MIN)
        q_us = tuple(lsu[j] + sum(a[i][j] * vb[i] for i in _R4) for j in _R4)
        k = -q_u / q_uu
        target = u + k
        clamped = jnp.abs(target) > lim
        k = jnp.where(clamped, jnp.clip(target, -lim, lim) - u, k)
        gain = tuple(jnp.where(clamped, 0.0, -q_us[j] / q_uu) for j in _R4)
        v_s = tuple(q_s[j] + gain[j] * q_uu * k + gain[j] * q_u + q_us[j] * k
                    for j in _R4)
        v_ss = tuple(tuple(q_ss[i][j] + q_uu * gain[i] * gain[j]
                           + gain[i] * q_us[j] + q_us[i] * gain[j]
                           for j in _R4) for i in _R4)
        v_ss = tuple(tuple(0.5 * (v_ss[i][j] + v_ss[j][i]) for j in _R4)
                     for i in _R4)
        return (v_s, v_ss), (k, gain)

    _, (k, gain) = jax.lax.scan(body, terminal, (*stage, forces), reverse=True,
                                unroll=_UNROLL)
    return k, gain


def _forward(data, states, forces, k, gain, alpha, cfg):
    """Closed-loop forward pass with step ``alpha``: new states, forces and cost."""
    h = jnp.asarray(cfg.plan_dt, forces.dtype)
    lim = data.force_limit

    def body(s, inp):
        s_ref, u_ref, kk, kg = inp
        du = sum(kg[i] * (s[i] - s_ref[i]) for i in _R4)
        u = jnp.clip(u_ref + alpha * kk + du, -lim, lim)
        return _model_step(data, s, u, cfg), (s, u, _stage_cost(data, s, u, h))

    s0 = tuple(a[0] for a in states)
    s_ref = tuple(a[:-1] for a in states)
    s_n, (new_states, new, costs) = jax.lax.scan(
        body, s0, (s_ref, forces, k, gain), unroll=_UNROLL)
    new_states = tuple(jnp.concatenate([a, b[None]])
                       for a, b in zip(new_states, s_n, strict=True))
    return new_states, new, jnp.sum(costs) + _terminal_cost(data, s_n, cfg)


def _pick(candidates, costs, nominal, cost):
    """The lowest-cost candidate (a pytree with a leading candidate axis), or the
    nominal one if none is lower. Selection by masks (no gather, no cond)."""
    best = jnp.argmin(costs)
    better = costs[best] < cost
    mask = jnp.arange(costs.shape[0]) == best

    def sel(c, n):
        m = mask.reshape((-1,) + (1,) * n.ndim)
        return jnp.where(better, jnp.sum(jnp.where(m, c, 0.0), axis=0), n)

    return (jax.tree_util.tree_map(sel, candidates, nominal),
            jnp.where(better, costs[best], cost))


def _ilqr_iteration(data, s0, nominal, cfg):
    states, forces, cost = nominal
    k, gain = _backward(data, states, forces, cfg)
    alphas = jnp.asarray(LINE_SEARCH, forces.dtype)
    cand_s, cand_u, costs = jax.vmap(
        lambda a: _forward(data, states, forces, k, gain, a, cfg))(alphas)
    (states, forces), cost = _pick((cand_s, cand_u), costs, (states, forces), cost)
    return states, forces, cost


def _gradient_iteration(data, s0, nominal, cfg):
    states, plan, cost = nominal
    lim = data.force_limit

    def objective(u):
        return _rollout(data, s0, u, cfg)[2]

    grad = jax.grad(objective)(plan)
    # diagonal scale: the force's own weight plus its effect through the terminal P
    h = jnp.asarray(cfg.plan_dt, plan.dtype)
    scale = 2.0 * data.r * h + 2.0 * jnp.max(jnp.abs(data.terminal)) * h * h
    direction = -grad / scale
    alphas = jnp.asarray(LINE_SEARCH, plan.dtype)
    cand = jnp.clip(plan[None] + alphas[:, None] * direction[None], -lim, lim)
    cand_s, cand_u, costs = jax.vmap(lambda u: _rollout(data, s0, u, cfg))(cand)
    (states, plan), cost = _pick((cand_s, cand_u), costs, (states, plan), cost)
    return states, plan, cost


def solve(data: MPCData, state0, plan, *, horizon: int, iterations: int,
          plan_dt: float, method: str = "ilqr", substeps: int = 1):
    """Improve ``plan`` ``(horizon,)`` [N] from ``state0`` ``(4,)`` by ``iterations``
    steps of ``method``. Returns ``(plan, costs)``: the improved plan (bounded) and
    the cost before and after each iteration, ``(iterations + 1,)``
    (non-increasing). Pure; jit/vmap (every argument but the static ones may be
    batched)."""
    cfg = _Settings(horizon=horizon, iterations=iterations, method=method,
                    plan_dt=float(plan_dt), substeps=substeps, shift=1)
    s0 = _as_tuple(jnp.asarray(state0, float))
    return _solve(data, s0, jnp.asarray(plan, float), cfg)


def _solve(data, s0, plan, cfg):
    it = _ilqr_iteration if cfg.method == "ilqr" else _gradient_iteration
    nominal = _rollout(data, s0, plan, cfg)

    def body(nom, _):
        nom = it(data, s0, nom, cfg)
        return nom, nom[2]

    (_, plan, _), costs = jax.lax.scan(body, nominal, None, length=cfg.iterations)
    return plan, jnp.concatenate([nominal[2][None], costs])


# ---------------------------------------------------------------------------------
# the controller
# ---------------------------------------------------------------------------------


def select_cost(data: MPCData, state0) -> MPCData:
    """The data one sample's plan uses: the balance cost (``balance_q``,
    ``balance_terminal``, no energy terms) when the measured angle ``state0[2]``,
    wrapped, is within ``balance_angle`` of upright, the swing-up cost otherwise.
    Elementwise (``jnp.where``), so a batch vectorises."""
    near = jnp.abs(wrap_angle(jnp.asarray(state0)[2])) < data.balance_angle
    zero = jnp.zeros_like(data.energy_weight)
    return data.replace(
        q=jnp.where(near, data.balance_q, data.q),
        terminal=jnp.where(near, data.balance_terminal, data.terminal),
        energy_weight=jnp.where(near, zero, data.energy_weight),
        energy_rate=jnp.where(near, zero, data.energy_rate))


def _pole_constant(model: CartPoleParams):
    """``c = ml / (J + ml^2)`` [1/m]: ``th_dd = c (g sin th - cos th x_dd)`` (the
    pole row of Eq. 4)."""
    ml = model.pole_mass * model.pole_com
    return ml / (model.pole_inertia + ml * model.pole_com)


def pole_regression(model: CartPoleParams, prev_obs, obs, period):
    """One sample of the pole-length regression ``y = c phi`` (pole row of Eq. 4,
    divided by g): ``phi = sin th - cos th x_dd / g``, ``y = th_dd / g`` with the
    accelerations the finite differences of the measured velocities over ``period``
    and the angle the two samples' mean. Returns ``(phi * y, phi^2)``."""
    g = model.gravity
    x_dd = (obs[1] - prev_obs[1]) / period
    th_dd = (obs[3] - prev_obs[3]) / period
    th = 0.5 * (obs[2] + prev_obs[2])
    phi = jnp.sin(th) - jnp.cos(th) * x_dd / g
    y = th_dd / g
    return jnp.stack([phi * y, phi * phi])


POLE_SCALE_RANGE = (0.7, 1.4)


def pole_scale(model: CartPoleParams, pole_stats):
    """The estimated pole-length factor ``s = c_model / c_hat`` (``c_hat = sum phi y
    / sum phi^2``, `pole_regression`), clipped to `POLE_SCALE_RANGE`: the plan's
    model is ``model`` with ``l -> s l`` and ``J -> s^2 J`` (the same pole, scaled)."""
    c_hat = pole_stats[0] / pole_stats[1]
    lo, hi = POLE_SCALE_RANGE
    return jnp.clip(_pole_constant(model) / c_hat, lo, hi)


def scaled_model(model: CartPoleParams, scale) -> CartPoleParams:
    """``model`` with its pole scaled by ``scale`` (``l -> s l``, ``J -> s^2 J``)."""
    return model.replace(pole_com=model.pole_com * scale,
                         pole_inertia=model.pole_inertia * scale * scale)


@dataclasses.dataclass(frozen=True)
class _MPCInit:
    cfg: _Settings

    def __call__(self, data: MPCData, key):
        del key
        model = data.model
        omega = jnp.sqrt(_pole_constant(model) * model.gravity)
        t = jnp.arange(self.cfg.horizon) * self.cfg.plan_dt
        amp = jnp.asarray(data.init_amplitude, float)
        plan = amp * jnp.sin(omega * t)
        prior = jnp.asarray(data.pole_prior, plan.dtype)
        return MPCState(
            plan=plan, last_obs=jnp.zeros(4, plan.dtype),
            started=jnp.zeros((), bool),
            pole_stats=jnp.stack([prior * _pole_constant(model), prior]).astype(
                plan.dtype))


@dataclasses.dataclass(frozen=True)
class _MPCAct:
    cfg: _Settings
    period: float

    def __call__(self, data: MPCData, state: MPCState, obs, key):
        del key
        s0 = jnp.asarray(obs, dtype=state.plan.dtype)
        stats = state.pole_stats
        plan_data = data
        if self.cfg.adapt:
            new = pole_regression(data.model, state.last_obs, s0, self.period)
            stats = stats + jnp.where(state.started & jnp.all(jnp.isfinite(new)),
                                      new, 0.0)
            plan_data = data.replace(
                model=scaled_model(data.model, pole_scale(data.model, stats)))
        plan_data = select_cost(plan_data, s0)
        plan, _ = _solve(plan_data, _as_tuple(s0), state.plan, self.cfg)
        n = self.cfg.shift
        warm = jnp.concatenate([plan[n:], jnp.broadcast_to(plan[-1], (n,))])
        force = jnp.where(valid_data(data), plan[0], jnp.nan)
        return force, MPCState(plan=warm, last_obs=s0, started=jnp.ones((), bool),
                               pole_stats=stats)


def _static_int(name, value, low=1):
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or (
            value < low):
        raise ValueError(f"make_mpc: {name} = {value!r} must be a static int >= {low}")
    return int(value)


def _static_float(name, value):
    try:
        v = float(value)
    except (TypeError, jax.errors.ConcretizationTypeError) as err:
        raise ValueError(f"make_mpc: {name} must be a concrete float [s]") from err
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"make_mpc: {name} = {value!r} must be a finite period > 0 s")
    return v


def terminal_weight(model: CartPoleParams, q, r):
    """The continuous-time Riccati solution P ``(4, 4)`` of the upright linearisation
    (Eq. 34) of ``model`` for ``Q = diag(q)``, ``R = r`` (`solve_care`), the
    cost-to-go ``X^T P X`` of the LQR law; traceable (NaN for an unstabilisable
    model)."""
    a, b = linearize(xi_of(model), model.gravity)
    return solve_care(a, b, jnp.diag(jnp.asarray(q, float)),
                      jnp.asarray(r, float).reshape(1, 1))


def _running_weights(name, value):
    """``value`` as ``(4,)`` running weights on ``z``, its shape and (when concrete)
    its entries checked before the Riccati solve of `_terminal` uses them."""
    w = jnp.asarray(value, float)
    if w.shape != (4,):
        raise ValueError(f"make_mpc: {name} must have shape (4,), got {w.shape}")
    if _concrete(w) and not (np.all(np.isfinite(np.asarray(w)))
                             and np.all(np.asarray(w) >= 0)):
        raise ValueError(f"make_mpc: {name} = {np.asarray(w).tolist()} must be "
                         "finite >= 0")
    return w


def _terminal(name, p, model, q, r, terminal_scale):
    """A terminal weight ``(4, 4)``, symmetrised: ``p``, or by default
    ``terminal_scale`` times `terminal_weight` of ``model`` for ``q``, ``r``."""
    if p is None:
        p = terminal_scale * terminal_weight(model, q, r)
    p = jnp.asarray(p, float)
    if p.shape != (4, 4):
        raise ValueError(f"make_mpc: {name} must have shape (4, 4), got {p.shape}")
    return 0.5 * (p + p.T)


def make_mpc(
    model: CartPoleParams | None = None,
    *,
    horizon: int = DEFAULT_HORIZON,
    iterations: int = DEFAULT_ITERATIONS,
    method: str = "ilqr",
    period: float = DEFAULT_PERIOD,
    plan_dt: float | None = None,
    substeps: int = 1,
    q=DEFAULT_Q,
    r=PAPER_R,
    terminal=None,
    terminal_scale=1.0,
    energy_weight=DEFAULT_ENERGY_WEIGHT,
    energy_rate=DEFAULT_ENERGY_RATE,
    rail_weight=DEFAULT_RAIL_WEIGHT,
    rail_margin=DEFAULT_RAIL_MARGIN,
    smoothing=DEFAULT_SMOOTHING,
    force_limit=None,
    init_amplitude=DEFAULT_INIT_AMPLITUDE,
    adapt: bool = True,
    pole_prior=DEFAULT_POLE_PRIOR,
    balance_q=DEFAULT_BALANCE_Q,
    balance_terminal=None,
    balance_angle=DEFAULT_BALANCE_ANGLE,
) -> Controller:
    """An MPC controller (swing-up and balance) planning on ``model``.

    Args:
      model: the internal model (`CartPoleParams`, one plant; default the nominal
        `CartPoleParams()`). Its friction is the smooth law with ``smoothing``.
      horizon: plan length in steps of ``plan_dt`` (static int >= 1; 40 = 0.8 s).
      iterations: solver iterations per sample (static int >= 1).
      method: static, ``"ilqr"`` or ``"gradient"`` (module docstring).
      period: sample period [s] (static; 0.02); the rollout's step must divide it.
      plan_dt: the plan's step [s] (static; default ``period``); ``period`` must be
        a whole multiple of it (the warm start shifts by ``period / plan_dt``).
      substeps: RK4 sub-steps of the model per ``plan_dt`` (static int >= 1).
      q: ``(4,)`` running weights on ``[x, x_d, 2 sin(th/2), th_d]`` (default
        `DEFAULT_Q`); r: force weight (> 0, default 1, the paper's R of Sec. 5.2).
      terminal: ``(4, 4)`` terminal weight; default ``terminal_scale`` times
        `terminal_weight` (the LQR cost-to-go of ``model`` for ``q``, ``r``).
      energy_weight, energy_rate, rail_weight, rail_margin, smoothing,
      force_limit, init_amplitude, pole_prior: `MPCData` (``force_limit`` default:
        the model's).
      adapt: static; estimate the pole's length online (`pole_regression`) and plan
        on the model with the estimated pole (`scaled_model`).
      balance_q: ``(4,)`` running weights of the balance cost (default the paper's
        LQR weights, `jaxpole.controllers.lqr.PAPER_Q`); balance_terminal: its
        ``(4, 4)`` terminal weight (default ``terminal_scale`` times
        `terminal_weight` for ``balance_q``, ``r``); balance_angle: [rad] the
        balance cost plans within this of upright (`select_cost`; 0 never).
    Returns:
      A `Controller` named ``"mpc"`` (data `MPCData`, state `MPCState`) with
      ``period``. A batch of controllers (one model per plant): build inside
      ``jax.vmap`` over the model and evaluate with ``batched_controller=True``.
    Raises:
      ValueError naming the argument: horizon, iterations or substeps not an int >=
      1, an unknown method, a period or plan_dt not finite > 0 or not a whole
      multiple, non-finite or negative weights, r <= 0, an invalid model (concrete
      inputs; traced ones make the controller command NaN instead).
    """
    model = CartPoleParams() if model is None else model
    if not isinstance(model, CartPoleParams):
        raise TypeError(f"make_mpc: model must be CartPoleParams, got {type(model)}")
    if model.batch_shape != ():
        raise ValueError(
            f"make_mpc: model must be one plant (scalar leaves), got batch shape "
            f"{model.batch_shape}; build a batch of controllers inside jax.vmap")
    horizon = _static_int("horizon", horizon)
    iterations = _static_int("iterations", iterations)
    substeps = _static_int("substeps", substeps)
    if method not in METHODS:
        raise ValueError(f"make_mpc: method must be one of {METHODS}, got {method!r}")
    period = _static_float("period", period)
    plan_dt = period if plan_dt is None else _static_float("plan_dt", plan_dt)
    shift = int(round(period / plan_dt))
    if shift < 1 or not math.isclose(shift * plan_dt, period, rel_tol=1e-6):
        raise ValueError(
            f"make_mpc: period = {period} s is not a whole multiple of plan_dt = "
            f"{plan_dt} s")
    if shift > horizon:
        raise ValueError(
            f"make_mpc: horizon = {horizon} steps of {plan_dt} s is shorter than one "
            f"period ({period} s)")
    q = _running_weights("q", q)
    balance_q = _running_weights("balance_q", balance_q)
    r = jnp.asarray(r, float)
    _check_scalar("r", r, positive=True)
    _check_scalar("terminal_scale", terminal_scale)
    if _concrete(model):
        try:
            model.validate()
        except ValueError as err:
            raise ValueError(f"make_mpc: model is invalid: {err}") from err
    terminal = _terminal("terminal", terminal, model, q, r, terminal_scale)
    balance_terminal = _terminal("balance_terminal", balance_terminal, model,
                                 balance_q, r, terminal_scale)
    # one dtype for every leaf (no weak types): a default model and a sampled one
    # then share the compiled program
    model = jax.tree_util.tree_map(lambda v: jnp.asarray(v, float), model)
    data = MPCData(
        model=model, q=q, r=r, terminal=terminal,
        energy_weight=jnp.asarray(energy_weight, float),
        energy_rate=jnp.asarray(energy_rate, float),
        rail_weight=jnp.asarray(rail_weight, float),
        rail_margin=jnp.asarray(rail_margin, float),
        smoothing=jnp.asarray(smoothing, float),
        force_limit=jnp.asarray(model.force_limit if force_limit is None
                                else force_limit, float),
        init_amplitude=jnp.asarray(init_amplitude, float),
        pole_prior=jnp.asarray(pole_prior, float),
        balance_q=balance_q,
        balance_terminal=balance_terminal,
        balance_angle=jnp.asarray(balance_angle, float),
    )
    _check_data(data)
    cfg = _Settings(horizon=horizon, iterations=iterations, method=method,
                    plan_dt=plan_dt, substeps=substeps, shift=shift,
                    adapt=bool(adapt))
    return Controller(data=data, init_fn=_MPCInit(cfg),
                      act_fn=_MPCAct(cfg, period=period),
                      period=period, name="mpc")
