"""Hard switching between a swing-up and a balance controller (Sec. 5.2, Remark 4).

The paper's switch is memoryless: at every sample the balance controller acts when the
measured pole angle, wrapped to ``[-pi, pi)``, satisfies ``abs(theta) < threshold``
(0.17 rad), and the swing-up controller acts otherwise. Because the angle is wrapped,
``theta`` and ``theta - 2 pi`` select the same branch and command the same force.

`make_switching` works for any two `Controller` objects (the model-based energy swing-up
and LQR, or the two DDPG agents of Sec. 4.2). The switching controller's ``data`` is a
pytree holding both sub-controllers and the threshold, so a batch of switching
controllers (one per plant) vmaps like any other controller.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxpole.controller import SWITCH_ANGLE, Controller
from jaxpole.dynamics import wrap_angle


@struct.dataclass
class SwitchingData:
    """Data of a switching controller (all pytree leaves).

    Attributes:
      swing_up: the `Controller` used away from upright.
      balance: the `Controller` used when ``abs(wrap(theta)) < threshold``.
      threshold: switching angle [rad] (traced: sweepable; scalar, or ``(B,)`` in a
        batch of switching controllers).
      release: hand-back angle [rad] >= threshold: once balancing, the balance
        controller keeps acting while ``abs(wrap(theta)) < release``. Equal to
        ``threshold`` (the paper's memoryless switch) unless set.
    """

    swing_up: Controller
    balance: Controller
    threshold: jax.Array
    release: jax.Array


@struct.dataclass
class SwitchingState:
    """Controller state: both sub-controllers' states and the active branch.

    Attributes:
      swing_up: ``ctrl_state`` of the swing-up controller.
      balance: ``ctrl_state`` of the balance controller.
      balancing: bool, True when the balance controller produced the last command
        (False after ``init``). With ``latch=True`` it stays True once set.
    """

    swing_up: object
    balance: object
    balancing: jax.Array


def _init(data: SwitchingData, key):
    k_s, k_b = jax.random.split(key)
    return SwitchingState(
        swing_up=data.swing_up.init(k_s),
        balance=data.balance.init(k_b),
        balancing=jnp.zeros((), bool),
    )


def balance_acts(err, was_balancing, threshold, release, latch: bool):
    """The switch rule: the balance controller acts at ``err = abs(wrap(theta)) <
    threshold``, and keeps acting after it has acted while ``err < release`` (or for
    good when the static ``latch`` is True). ``was_balancing``: it produced the last
    command."""
    kept = was_balancing if latch else was_balancing & (err < release)
    return (err < threshold) | kept


@dataclasses.dataclass(frozen=True)
class _SwitchAct:
    """Hashable act function (equal settings -> equal function -> no retrace)."""

    latch: bool

    def __call__(self, data: SwitchingData, state: SwitchingState, obs, key):
        k_s, k_b = jax.random.split(key)
        use_balance = balance_acts(
            jnp.abs(wrap_angle(obs[2])), state.balancing, data.threshold,
            data.release, self.latch,
        )
        f_s, s_s = data.swing_up.act(state.swing_up, obs, k_s)
        f_b, s_b = data.balance.act(state.balance, obs, k_b)
        force = jnp.where(use_balance, jnp.asarray(f_b), jnp.asarray(f_s))
        # traced angles skip `make_switching`'s checks: an invalid switch commands
        # NaN, never a plausible force
        valid = ((data.threshold > 0) & (data.threshold <= jnp.pi)
                 & (data.release >= data.threshold) & (data.release <= jnp.pi))
        force = jnp.where(valid, force, jnp.nan)

        # Only the active sub-controller's state advances.
        def pick(new, old, active):
            return jax.tree_util.tree_map(
                lambda n, o: jnp.where(active, n, o), new, old
            )

        new_state = SwitchingState(
            swing_up=pick(s_s, state.swing_up, ~use_balance),
            balance=pick(s_b, state.balance, use_balance),
            balancing=use_balance,
        )
        return force, new_state


def _common_period(swing_up: Controller, balance: Controller):
    p_s, p_b = swing_up.period, balance.period
    if p_s is None and p_b is None:
        return None
    if p_s is None or p_b is None or not np.isclose(float(p_s), float(p_b), rtol=1e-9):
        raise ValueError(
            f"make_switching: swing_up.period = {p_s!r} and balance.period = {p_b!r} "
            "differ; both sub-controllers must run at the same sample period "
            "(or both None, every simulation step)"
        )
    return p_s


def make_switching(
    swing_up: Controller,
    balance: Controller,
    threshold: float = SWITCH_ANGLE,
    *,
    latch: bool = False,
    release: float | None = None,
    name: str = "switching",
) -> Controller:
    """Swing-up away from upright, balance near it (the paper's hard switch).

    ``force = balance(obs)`` if ``abs(wrap_angle(obs[2])) < threshold`` else
    ``swing_up(obs)``.

    Args:
      swing_up, balance: `Controller` s of one sample ``period`` (ValueError otherwise).
      threshold: [rad] in ``(0, pi]`` (0.17, Remark 4), a traced leaf (batch shape for a
        batch of controllers, or build inside ``jax.vmap``).
      latch: static; once balancing, balance for the rest of the episode.
      release: hysteresis [rad], ``threshold <= release <= pi``: balance until
        ``abs(theta) >= release``; None (default) is the paper's memoryless switch.
    Returns a `Controller` (state `SwitchingState`): only the active part's state
    advances; both branches are computed (a select): gradients through the active."""
    for arg, c in (("swing_up", swing_up), ("balance", balance)):
        if not isinstance(c, Controller):
            raise TypeError(
                f"make_switching: {arg} must be a jaxpole Controller, got {type(c)}"
            )
    if not isinstance(latch, bool):
        raise TypeError(f"make_switching: latch must be a bool, got {latch!r}")
    if not isinstance(threshold, jax.core.Tracer):
        thr = np.asarray(threshold, dtype=float)
        if not np.all(np.isfinite(thr)) or np.any(thr <= 0) or np.any(thr > np.pi):
            raise ValueError(
                f"make_switching: threshold = {thr.tolist()!r} is invalid; it must be "
                "a finite angle in (0, pi] rad"
            )
    if release is None:
        release = threshold
    elif not isinstance(release, jax.core.Tracer):
        rel = np.asarray(release, dtype=float)
        if (not isinstance(threshold, jax.core.Tracer)
                and (not np.all(np.isfinite(rel)) or np.any(rel < thr)
                     or np.any(rel > np.pi))):
            raise ValueError(
                f"make_switching: release = {rel.tolist()!r} is invalid; it must be "
                f"an angle in [threshold, pi] = [{thr.tolist()!r}, pi] rad"
            )
    period = _common_period(swing_up, balance)
    data = SwitchingData(
        swing_up=swing_up, balance=balance, threshold=jnp.asarray(threshold, float),
        release=jnp.asarray(release, float),
    )
    return Controller(
        data=data,
        init_fn=_init,
        act_fn=_SwitchAct(latch=latch),
        period=period,
        name=name,
    )
