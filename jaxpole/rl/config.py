"""Training configuration: one frozen dataclass, validated before anything is traced.

`TrainConfig` holds the paper's Table 2 values as defaults (buffer 1e6, batch 128,
gamma 0.95, tau 1e-3, epsilon 1 -> 0.01 with decay 0.005) and the options that make
DDPG more robust (all off by default): ``twin_critic`` (clipped double Q, Fujimoto et
al.), ``layer_norm`` critics/actors, ``privileged_critic`` (an asymmetric critic that
also sees the randomised plant parameters, `jaxpole.env.plant_features`; the actor,
and so the policy, never does), ``privileged_state`` (the critic also sees the true,
noise-free state, for actors that see noisy observations or the filter's estimate),
``target_noise`` (target-policy smoothing),
``per_env_noise``, ``updates_per_step`` above 1 (higher update-to-data ratio), and the
environment's ``crash_penalty="remaining"``; ``validation_plants`` keeps the actor that
scores best greedily on a validation set (`jaxpole.rl.validation`), and
``validation_every`` / ``validation_from`` validate every that many iterations from
that iteration on (the actor of a DDPG run changes quickly: scores 10-30 points apart
100 iterations apart are common, so frequent validation finds better actors);
``actor_average = r`` adds a Polyak average of the actor (``avg <- avg + r (actor -
avg)`` once per iteration, a horizon of about ``1 / r`` iterations) as a second
candidate of that validation; ``validation_sensing="paper_ekf"`` validates under
the paper's sensor noise seen through the extended Kalman filter on the nominal plant
(`jaxpole.controllers.make_filtered`), so the kept actor is the one that does best
under that noise, not without it;
``noise_space="ekf"`` trains on the extended Kalman filter's estimate of the noisy
measurements (the nominal plant, as in front of the composite at evaluation;
``filter_start`` ``"measurement"`` or ``"state"``, `jaxpole.env`), so the policy
sees the estimate's correlated errors instead of a noise-free state;
``noise_fraction`` lets only that share of the environments observe with noise (the
others see the true state);
``top_start_fraction`` starts a share of the episodes near the top;
``lr_decay = (begin, end)`` decays both learning rates linearly, over those
iterations, to ``lr_final_fraction`` of their value (`jaxpole.rl.ddpg.lr_multiplier`);
``action_friction`` adds a Coulomb feed-forward to the actor's force;
``action_history`` adds to each of the ``obs_history`` frames the normalised force
applied in the step before it (`jaxpole.rl.history`), so the policy sees how the
plant answered what was done to it, exploration noise included;
``start_states`` (a ``.npy`` file of ``(K, 4)`` states) starts a share
``start_states_fraction`` of the episodes from those states (e.g. a swing-up agent's
hand-over states, `jaxpole.rl.arrivals`);
``handover`` trains the swing-up agent with a frozen, exported balancing actor in the
loop (it acts at ``|theta| < handover_threshold``, as in the composite controller, so
the swing-up agent learns to deliver the pole where that balancer can hold it).
`paper_config` and `stable_config` give the two configurations trained and reported
side by side.

Sizes and loop lengths are static (they shape the jitted program); rates, gamma and tau
are plain floats baked into the trace. ``config.validate()`` runs in ``__post_init__``
and raises ``ValueError`` naming the field, the value and what is allowed.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from typing import Any

from jaxpole.env import (
    CRASH_PENALTIES,
    FILTER_STARTS,
    NOISE_SPACES,
    SENSOR_SAMPLES,
    TASKS,
)

INIT_FIELDS = ("init_x", "init_x_dot", "init_theta", "init_theta_dot")
# sensing of the greedy validation (`jaxpole.rl.validation`)
VALIDATION_SENSING = ("none", "paper_ekf")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    task: str = "swingup"
    # parallelism and length
    num_envs: int = 256
    iterations: int = 2000  # collection steps per environment
    chunk_iterations: int = 100  # iterations per jitted chunk (progress/checkpoint)
    updates_per_step: int = 1  # gradient updates per collection step
    warmup_steps: int = 10_000  # transitions in the buffer before updates start
    # DDPG (Table 2)
    buffer_size: int = 1_000_000
    batch_size: int = 128
    gamma: float = 0.95
    tau: float = 1e-3
    actor_lr: float = 1e-4
    critic_lr: float = 1e-3
    lr_decay: tuple[int, int] | None = None  # (begin, end) iterations of linear decay
    lr_final_fraction: float = 0.1  # both rates end at this fraction of their start
    max_grad_norm: float = 10.0
    reward_scale: float = 0.01  # rewards are multiplied by this for the critic
    hidden: tuple[int, ...] = (128, 200)
    # exploration (Table 2, noise.py)
    noise: str = "ou"
    noise_sigma: float = 0.3  # in normalised action units (x 6 N)
    ou_theta: float = 0.15
    eps_start: float = 1.0
    eps_end: float = 0.01
    eps_decay: float = 0.005
    decay_every: int = 500  # env steps (all envs) per decay tick
    per_env_noise: bool = False
    # stabilisers
    twin_critic: bool = False
    privileged_critic: bool = False  # the critic also sees the plant (asymmetric)
    privileged_state: bool = False  # ... and the true state (the actor: obs only)
    layer_norm: bool = False
    target_noise: float = 0.0  # std of target-policy smoothing (normalised units)
    target_noise_clip: float = 0.5
    obs_history: int = 1  # policy/critic see the last k observations (noise filter)
    action_history: bool = False  # each history frame also holds the applied force
    n_step: int = 1  # n-step returns (bootstrapping only past termination-free steps)
    policy_delay: int = 1  # TD3: actor + target updates every k critic updates
    # model selection (validation.py): greedy score after every chunk, keep the best
    validation_plants: int = 0  # Table-3 plants per validation (0: off, keep last)
    actor_average: float = 0.0  # per-iteration rate of a Polyak-averaged actor (0: off)
    validation_seed: int = 2024  # key of the validation plants (scoring uses 123)
    validation_every: int = 0  # iterations between validations (0: once per chunk)
    validation_from: int = 0  # first iteration validated (earlier ones are not)
    validation_sensing: str = "none"  # or "paper_ekf" (validation.VALIDATION_SENSING)
    # environment
    noise_variance: float | tuple[float, ...] = 0.01
    noise_space: str = "observation"  # "state", or "ekf": the filter's estimate
    filter_start: str = "measurement"  # or "state" (noise_space="ekf", env.py)
    noise_fraction: float = 1.0  # share of the envs that observe with noise (the
    # others the true state), in (0, 1]
    crash_penalty: str = "paper"
    x_weight: float = 1.0  # weight of x^2 in Eq. (40)/(41) (paper: 1)
    x_dot_weight: float = 0.0  # weight of x_dot^2 (paper: 0, not in the reward)
    energy_weight: float = 0.0  # pseudo-energy shaping (env.py; paper: 0)
    top_start_fraction: float = 0.0  # episodes started near the top (env.py; paper: 0)
    start_states: str | None = None  # .npy (K, 4) bank of initial states (env.py)
    start_states_fraction: float = 0.5  # share of episodes started from that bank
    action_friction: float = 0.0  # [N] Coulomb feed-forward (networks.actor_force)
    # swing-up with a frozen balancer in the loop: path prefix of an exported actor
    # that takes over at |theta| < handover_threshold (None: the paper's separate
    # training)
    handover: str | None = None
    handover_threshold: float = 0.17  # [rad]
    episode_seconds: float = 10.0
    dt: float = 0.02
    substeps: int = 2
    # initial-state ranges (lo, hi) [m, m/s, rad, rad/s]; None = Sec. 5.3.1's
    init_x: tuple[float, float] | None = None
    init_x_dot: tuple[float, float] | None = None
    init_theta: tuple[float, float] | None = None
    init_theta_dot: tuple[float, float] | None = None

    def __post_init__(self):
        if isinstance(self.hidden, list):
            object.__setattr__(self, "hidden", tuple(self.hidden))
        if isinstance(self.noise_variance, list):
            object.__setattr__(self, "noise_variance", tuple(self.noise_variance))
        for name in (*INIT_FIELDS, "lr_decay"):
            if isinstance(getattr(self, name), list):
                object.__setattr__(self, name, tuple(getattr(self, name)))
        self.validate()

    def validate(self) -> TrainConfig:
        def bad(name, allowed):
            raise ValueError(
                f"TrainConfig.{name} = {getattr(self, name)!r} is invalid: {allowed}"
            )

        choices = dict(
            task=TASKS,
            noise=("ou", "gaussian"),
            noise_space=NOISE_SPACES,
            filter_start=FILTER_STARTS,
            crash_penalty=CRASH_PENALTIES,
            validation_sensing=VALIDATION_SENSING,
        )
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                bad(name, f"must be one of {allowed}")
        for name in (
            "num_envs",
            "iterations",
            "chunk_iterations",
            "updates_per_step",
            "buffer_size",
            "batch_size",
            "decay_every",
            "substeps",
            "n_step",
            "policy_delay",
        ):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
                bad(name, "must be a positive int")
        for name in ("warmup_steps", "validation_plants", "validation_seed",
                     "validation_every", "validation_from"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                bad(name, "must be an int >= 0")
        if not self.hidden or any(
            (not isinstance(h, int)) or h <= 0 for h in self.hidden
        ):
            bad("hidden", "must be a non-empty tuple of positive ints")

        def real(name):
            v = getattr(self, name)
            if (
                isinstance(v, bool)
                or not isinstance(v, int | float)
                or not math.isfinite(v)
            ):
                bad(name, "must be a finite number")
            return float(v)

        if not 0.0 <= real("gamma") <= 1.0:
            bad("gamma", "must lie in [0, 1]")
        if not 0.0 < real("tau") <= 1.0:
            bad("tau", "must lie in (0, 1]")
        for name in (
            "actor_lr",
            "critic_lr",
            "max_grad_norm",
            "reward_scale",
            "dt",
            "episode_seconds",
        ):
            if real(name) <= 0:
                bad(name, "must be > 0")
        for name in (
            "noise_sigma",
            "target_noise",
            "target_noise_clip",
            "eps_end",
            "x_weight",
            "x_dot_weight",
            "energy_weight",
            "action_friction",
        ):
            if real(name) < 0:
                bad(name, "must be >= 0")
        if self.noise_space == "ekf":
            var = self.noise_variance
            var = var if isinstance(var, tuple) else (var,) * 5
            if len(var) != 5 or not all(
                isinstance(v, int | float) and math.isfinite(v) and v > 0
                for v in (var[0], var[1], var[2], var[4])
            ):
                bad("noise_variance", "with noise_space='ekf' must be > 0 on every "
                    "measured state (a number, or 5 values: components 0, 1, 2 and 4 "
                    "are the filter's R)")
            if self.substeps % SENSOR_SAMPLES:
                bad("substeps", f"with noise_space='ekf' must be a multiple of "
                    f"{SENSOR_SAMPLES} (the filter samples {SENSOR_SAMPLES} times per "
                    "step)")
        if not 0.0 < real("noise_fraction") <= 1.0:
            bad("noise_fraction", "must lie in (0, 1] (the share of the environments "
                "that observe with sensor noise)")
        if round(self.noise_fraction * self.num_envs) < 1:
            bad("noise_fraction", f"leaves none of the {self.num_envs} environments "
                "observing with noise: round(noise_fraction * num_envs) must be >= 1")
        if not 0.0 <= real("top_start_fraction") <= 1.0:
            bad("top_start_fraction", "must lie in [0, 1]")
        if not 0.0 <= real("start_states_fraction") <= 1.0:
            bad("start_states_fraction", "must lie in [0, 1]")
        if self.start_states is not None and not (
            isinstance(self.start_states, str) and os.path.isfile(self.start_states)
        ):
            bad("start_states", "must be None or the path of a .npy file of (K, 4) "
                "states (jaxpole.rl.arrivals writes one)")
        for name in ("action_history", "privileged_critic", "privileged_state"):
            if not isinstance(getattr(self, name), bool):
                bad(name, "must be True or False")
        if not 0.0 <= real("actor_average") < 1.0:
            bad("actor_average", "must lie in [0, 1) (0: no averaged actor)")
        if self.actor_average > 0 and self.validation_plants == 0:
            bad("actor_average", "needs validation_plants > 0: the averaged actor is "
                "a candidate of the greedy validation")
        if not 0.0 <= real("ou_theta") <= 1.0:
            bad("ou_theta", "must lie in [0, 1]")
        if not 0.0 <= real("eps_decay") < 1.0:
            bad("eps_decay", "must lie in [0, 1)")
        if real("eps_start") < self.eps_end:
            bad("eps_start", f"must be >= eps_end = {self.eps_end}")
        if self.batch_size > self.buffer_size:
            raise ValueError(
                f"TrainConfig.batch_size = {self.batch_size} is larger than "
                f"buffer_size = {self.buffer_size}; batch_size must be <= buffer_size"
            )
        if self.num_envs > self.buffer_size:
            raise ValueError(
                f"TrainConfig.num_envs = {self.num_envs} is larger than buffer_size = "
                f"{self.buffer_size}; one collection step must fit in the buffer"
            )
        if self.iterations % self.chunk_iterations:
            raise ValueError(
                f"TrainConfig.iterations = {self.iterations} is not a multiple of "
                f"chunk_iterations = {self.chunk_iterations}"
            )
        if self.validation_every and self.chunk_iterations % self.validation_every:
            bad("validation_every", "must divide chunk_iterations = "
                f"{self.chunk_iterations} (or be 0: once per chunk)")
        if self.validation_plants and self.validation_from > self.iterations - (
            self.validation_every or self.chunk_iterations
        ):
            bad("validation_from", "must leave at least one validation before "
                f"iterations = {self.iterations}")
        for name in INIT_FIELDS:
            v = getattr(self, name)
            if v is None:
                continue
            ok = (
                isinstance(v, tuple)
                and len(v) == 2
                and all(
                    isinstance(b, int | float)
                    and not isinstance(b, bool)
                    and math.isfinite(b)
                    for b in v
                )
                and v[0] <= v[1]
            )
            if not ok:
                bad(name, "must be None or a pair (lo, hi) of finite numbers, lo <= hi")
        if self.lr_decay is not None:
            v = self.lr_decay
            if not (
                isinstance(v, tuple) and len(v) == 2
                and all(isinstance(b, int) and not isinstance(b, bool) for b in v)
                and 0 <= v[0] < v[1]
            ):
                bad("lr_decay", "must be None or (begin, end) iterations, ints with "
                    "0 <= begin < end")
        if not 0.0 < real("lr_final_fraction") <= 1.0:
            bad("lr_final_fraction", "must lie in (0, 1]")
        if real("handover_threshold") <= 0:
            bad("handover_threshold", "must be > 0 [rad]")
        if self.handover is not None:
            if not isinstance(self.handover, str):
                bad("handover", "must be None or the path prefix of an exported actor")
            for ext in (".npz", ".json"):
                if not os.path.isfile(self.handover + ext):
                    bad("handover", f"no exported actor there ({self.handover + ext!r} "
                        "not found); export one with `jaxpole train`")
        if round(self.episode_seconds / self.dt) < 1:
            bad("episode_seconds", f"must be at least one step of dt = {self.dt}")
        return self

    @property
    def num_chunks(self) -> int:
        return self.iterations // self.chunk_iterations

    @property
    def total_env_steps(self) -> int:
        return self.iterations * self.num_envs

    def replace(self, **changes) -> TrainConfig:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(
                f"unknown TrainConfig field(s) {sorted(unknown)}; "
                f"known: {sorted(known)}"
            )
        return cls(**d)

    @classmethod
    def load(cls, path: str) -> TrainConfig:
        """Read a JSON config file (keys are `TrainConfig` fields)."""
        with open(path) as f:
            return cls.from_dict(json.load(f))


def paper_config(task: str = "swingup", **changes) -> TrainConfig:
    """Table 2 as written: one critic, OU noise, Eq. (40)/(41), no stabilisers."""
    return TrainConfig(task=task, **changes)


def stable_config(task: str = "swingup", **changes) -> TrainConfig:
    """Table 2 plus stabilisers: twin critics, layer norm, target smoothing,
    per-environment noise and the ``"remaining"`` crash penalty."""
    base = dict(
        task=task,
        twin_critic=True,
        layer_norm=True,
        target_noise=0.2,
        per_env_noise=True,
        crash_penalty="remaining",
    )
    base.update(changes)
    return TrainConfig(**base)
