"""What a real rig adds to the ideal model: sensor noise, quantisation, actuator delay.

`Realism` is a pytree: the noise levels and quantisation steps are traced leaves (so one
jit serves a sweep of them), the actuator delay in control steps is static.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

# Sec. 4.3: zero-mean Gaussian noise of variance 0.01 on every measured state
PAPER_NOISE_VARIANCE = 0.01
PAPER_NOISE_STD = float(np.sqrt(PAPER_NOISE_VARIANCE))  # 0.1
# [s] the rig's sample period (100 Hz): sensors read and controllers act at it, and
# the rollouts step at it unless told otherwise
SAMPLE_PERIOD = 0.01
# [s] the integration step a controller is scored on (RK4, exact stick-slip
# friction): success at 1 ms matches 0.1 ms within the 95 % Wilson intervals, at
# 10 ms it does not (``eval/scoring_step.py``), whatever step a policy trained at
SCORING_STEP = 0.001


def scoring_substeps(step: float = SCORING_STEP, dt: float = SAMPLE_PERIOD) -> int:
    """RK4 sub-steps per sample ``dt`` [s] that integrate the plant at ``step`` [s]
    (``dt`` must be a whole multiple of ``step``: ValueError otherwise)."""
    n = int(round(dt / step)) if step > 0 else 0
    if n < 1 or not math.isclose(n * step, dt, rel_tol=1e-6):
        raise ValueError(f"scoring step {step!r} s must divide the sample dt = {dt} s "
                         "a whole number of times")
    return n


@struct.dataclass
class Realism:
    """Measurement and actuation imperfections.

    Attributes:
      noise_std: ``(4,)`` standard deviations of zero-mean Gaussian noise added to the
        measured ``[x, x_dot, theta, theta_dot]`` (the paper's: `PAPER_NOISE_STD`).
      quantisation: ``(4,)`` quantisation steps of the measurement (0 = none), e.g. the
        encoder resolutions [m, m/s, rad, rad/s]. Applied before the noise.
      delay_steps: static int, the commanded force reaches the plant this many control
        steps late (0 = none); the plant sees 0 N until then.
    """

    noise_std: jax.Array = struct.field(default_factory=lambda: jnp.zeros(4))
    quantisation: jax.Array = struct.field(default_factory=lambda: jnp.zeros(4))
    delay_steps: int = struct.field(pytree_node=False, default=0)

    def __post_init__(self):
        for name in ("noise_std", "quantisation"):
            value = getattr(self, name)
            # checks on concrete values only: tracers, and the placeholders of
            # ahead-of-time compilation or tree unflattening, pass through
            concrete = isinstance(value, int | float | list | tuple | np.ndarray
                                  | jax.Array)
            if isinstance(value, jax.core.Tracer) or not concrete:
                continue
            arr = np.asarray(value, dtype=float)
            if arr.shape[-1:] != (4,) and arr.shape != ():
                raise ValueError(
                    f"Realism.{name} must have shape (4,), got {arr.shape}"
                )
            if not np.all(np.isfinite(arr)) or np.any(arr < 0):
                raise ValueError(
                    f"Realism.{name} = {arr.tolist()} is invalid: "
                    "must be finite and >= 0"
                )
        if not isinstance(self.delay_steps, int) or self.delay_steps < 0:
            raise ValueError(
                f"Realism.delay_steps must be an int >= 0, got {self.delay_steps!r}"
            )


# A lab rig's sensors (the complexpendulum rig of shared/data): encoder steps of
# 5.74e-5 m and 2 pi / 4096 rad with about one count of noise; the velocities come
# from the rig's filters, noisier. [m, m/s, rad, rad/s]
LAB_QUANTISATION = (5.7373046875e-05, 0.0, 0.0015339807878856412, 0.0)
LAB_NOISE_STD = (5e-5, 0.01, 5e-4, 0.05)


def lab_sensing() -> Realism:
    """Encoder quantisation plus small noise (`LAB_QUANTISATION`, `LAB_NOISE_STD`):
    what a lab rig's sensors give."""
    return Realism(noise_std=jnp.asarray(LAB_NOISE_STD),
                   quantisation=jnp.asarray(LAB_QUANTISATION))


def paper_sensor_noise(variance: float = PAPER_NOISE_VARIANCE) -> Realism:
    """Zero-mean Gaussian noise of the given variance on every state (Sec. 4.3)."""
    return Realism(noise_std=jnp.full(4, float(np.sqrt(variance))))


SENSING = ("none", "lab", "paper")


def sensing(name: str) -> Realism | None:
    """The named sensing: ``"none"`` exact measurements (None), ``"lab"``
    `lab_sensing`, ``"paper"`` `paper_sensor_noise` (variance `PAPER_NOISE_VARIANCE`).

    Raises:
      ValueError: ``name`` is not one of `SENSING`.
    """
    if name == "none":
        return None
    if name == "lab":
        return lab_sensing()
    if name == "paper":
        return paper_sensor_noise()
    raise ValueError(f"sensing must be one of {SENSING}, got {name!r}")


def quantise(value, step):
    """Round ``value`` to a multiple of ``step`` (``step == 0``: unchanged)."""
    safe = jnp.where(step > 0, step, 1.0)
    return jnp.where(step > 0, jnp.round(value / safe) * safe, value)


def measure(realism: Realism | None, state: jax.Array, key: jax.Array) -> jax.Array:
    """The measured state the controller sees: quantised, then noisy. Shape ``(4,)``."""
    if realism is None:
        return state
    obs = quantise(state, realism.quantisation)
    return obs + realism.noise_std * jax.random.normal(key, state.shape, state.dtype)
