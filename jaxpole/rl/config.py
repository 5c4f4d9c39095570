"""Training configuration: two small frozen dataclasses, validated before any tracing.

`TrainConfig` describes one DDPG run: the loop (environments, iterations, updates per
environment step, replay), the agent (Table 2's rates and networks, and TD3's
stabilisers: twin critics, target smoothing, delayed policy updates; n-step returns,
layer norm, an asymmetric critic, mirrored critic batches) and the exploration
noise. `EnvConfig` (``TrainConfig.env``) describes the environment the run trains
in, which `jaxpole.rl.envs.make_env` composes from the environment core and its
wrappers (observation history, sensor noise, start ranges, starts from the
hanging rest); a swing-up run's hand-over balancer is a value beside the config
(`jaxpole.rl.envs.Balancer`), not a field of it. Defaults are Table 2 as written
(`paper_config`): buffer 1e6, batch 128, gamma 0.95, tau 1e-3, rates 1e-4 / 1e-3,
OU noise decaying per episode. The named recipes (the shipped one among them) are
`jaxpole.rl.recipes`.

What is fixed, not configurable (no shipped recipe changes it): the epsilon schedule
of Table 2 (1 -> 0.01, decay 0.005 per tick of 500 environment steps;
`jaxpole.rl.noise`), the OU constant 0.15, the gradient clip (norm 10),
the reward scale 0.01 seen by the critic, the target-smoothing clip 0.5, the
crash penalties of Eq. (40)/(41), the control step 0.02 s and the 10 s episodes.

Static (shape the compiled program): sizes, loop lengths, network widths, the
noise kind, the booleans and the environment. Traced (leaves of the training
state, `jaxpole.rl.agent.Hyper`): ``gamma``, ``tau``, ``actor_lr``, ``critic_lr``,
``target_noise``, ``noise_sigma``, the actor's cool-down
(``actor_cooldown`` with ``iterations``); runs that differ only in those, in
``iterations`` or in the seed share one compiled program. `TrainConfig.static_key`
is the part that shapes the program.

``validate()`` runs in ``__post_init__`` and raises ``ValueError`` naming the field,
the value and what is allowed. `TrainConfig.from_dict` / `load` refuse unknown
fields and name the file of a JSON that does not parse.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

TASKS = ("swingup", "balance")
NOISES = ("ou", "gaussian")
START_FIELDS = ("x", "x_dot", "theta", "theta_dot")


def _bad(owner: str, name: str, value, allowed: str):
    raise ValueError(f"{owner}.{name} = {value!r} is invalid: {allowed}")


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_real(v) -> bool:
    return (
        isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
    )


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """The training environment (`jaxpole.rl.envs.make_env` builds it).

    Attributes:
      obs_history: the policy and critic see the last k observations, newest first
        (the `ObservationHistory` wrapper); 1: the observation alone.
      noise_variance: variance of the zero-mean Gaussian sensor noise on the five
        observed features (Sec. 4.3: 0.01; 0: exact observations).
      sensor_noise_std: ``[x, x_dot, theta, theta_dot]`` standard deviations [m,
        m/s, rad, rad/s] of zero-mean Gaussian noise on the measured state, before
        the features are formed (the `ObservationNoise` wrapper with
        ``space="state"``: noise where a rig's sensors make it, as
        `jaxpole.plant.measure` does). None: none.
      start: initial-state ranges replacing Sec. 5.3.1's, ``{name: [lo, hi]}`` with
        names among ``x`` [m], ``x_dot`` [m/s], ``theta`` [rad, 0 upright],
        ``theta_dot`` [rad/s]; None: the paper's.
      hanging_starts: the fraction of the episodes that start from the pole hanging
        at rest instead (the `HangingStarts` wrapper; swing-up only). 0: none.
      filtered_episodes: the fraction of the episodes in which the policy (and the
        hand-over balancer) observe the extended Kalman filter's estimate from
        measurements with the paper's noise (Sec. 4.3), as behind
        `jaxpole.controllers.make_filtered` in the study (the
        `FilteredObservation` wrapper, drawn per episode); 0: none.
      substeps: RK4 sub-steps of the training plant per 0.02 s control step
        (`jaxpole.env.CartPole`): 2 integrates at 10 ms, 20 at 1 ms (the step the
        study scores on, `jaxpole.experiments.scoring.SCORING_STEP`).
    """

    obs_history: int = 1
    noise_variance: float = 0.01
    sensor_noise_std: Any = None
    start: Any = None
    hanging_starts: float = 0.0
    filtered_episodes: float = 0.0
    substeps: int = 2

    def __post_init__(self):
        std = self.sensor_noise_std
        std = std.tolist() if hasattr(std, "tolist") else std  # an array
        if isinstance(std, list):  # JSON, or an array's values
            object.__setattr__(self, "sensor_noise_std", tuple(std))
        if isinstance(self.start, dict):
            start = {k: tuple(v) if isinstance(v, list) else v
                     for k, v in self.start.items()}
            object.__setattr__(self, "start", tuple(sorted(start.items())))
        self.validate()

    def validate(self) -> EnvConfig:
        if not _is_int(self.obs_history) or self.obs_history < 1:
            _bad("EnvConfig", "obs_history", self.obs_history, "must be an int >= 1")
        v = self.noise_variance
        if not _is_real(v) or v < 0:
            _bad("EnvConfig", "noise_variance", v, "must be a finite number >= 0")
        std = self.sensor_noise_std
        if std is not None and not (isinstance(std, tuple) and len(std) == 4
                                    and all(_is_real(v) and v >= 0 for v in std)):
            _bad("EnvConfig", "sensor_noise_std", std,
                 "must be None or 4 finite numbers >= 0 (std of [x, x_dot, theta, "
                 "theta_dot] in m, m/s, rad, rad/s)")
        if not _is_int(self.substeps) or self.substeps < 1:
            _bad("EnvConfig", "substeps", self.substeps, "must be an int >= 1 (RK4 "
                 "sub-steps per 0.02 s control step)")
        for name in ("hanging_starts", "filtered_episodes"):
            v = getattr(self, name)
            if not _is_real(v) or not 0 <= v <= 1:
                _bad("EnvConfig", name, v, "must be a fraction in [0, 1]")
        if self.start is not None:
            if not isinstance(self.start, tuple):
                _bad("EnvConfig", "start", self.start,
                     f"must be None or a dict {{name: [lo, hi]}}, names in "
                     f"{START_FIELDS}")
            for item in self.start:
                name, rng = item if isinstance(item, tuple) and len(item) == 2 else (
                    item, None)
                if name not in START_FIELDS:
                    _bad("EnvConfig", "start", dict(self.start),
                         f"names must be among {START_FIELDS}, got {name!r}")
                ok = (isinstance(rng, tuple) and len(rng) == 2
                      and all(_is_real(b) for b in rng) and rng[0] <= rng[1])
                if not ok:
                    _bad("EnvConfig", "start", dict(self.start),
                         f"{name!r} must be a pair [lo, hi] of finite numbers, "
                         "lo <= hi")
        return self

    @property
    def start_ranges(self) -> dict[str, tuple[float, float]]:
        return {} if self.start is None else dict(self.start)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["start"] = (None if self.start is None
                      else {k: list(v) for k, v in self.start})
        if self.sensor_noise_std is not None:
            d["sensor_noise_std"] = list(self.sensor_noise_std)
        return d


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One DDPG run (see the module docstring). Defaults: Table 2 as written."""

    task: str = "swingup"
    # the loop
    num_envs: int = 256
    iterations: int = 2000  # collection steps per environment
    chunk_iterations: int = 100  # iterations per compiled chunk (progress, checkpoint)
    updates_per_step: int = 1  # gradient updates per collection step
    warmup_steps: int = 10_000  # transitions in the buffer before updates start
    buffer_size: int = 1_000_000
    batch_size: int = 128
    # the agent (Sec. 4.1, Table 2)
    gamma: float = 0.95
    tau: float = 1e-3
    actor_lr: float = 1e-4
    critic_lr: float = 1e-3
    hidden: tuple[int, ...] = (128, 200)
    # stabilisers
    twin_critic: bool = False  # clipped double Q (TD3)
    layer_norm: bool = False  # LayerNorm before each hidden ReLU
    target_noise: float = 0.0  # std of target-policy smoothing (normalised action)
    n_step: int = 1  # n-step returns
    policy_delay: int = 1  # actor and targets updated every k critic updates (TD3)
    actor_cooldown: float = 0.0  # last fraction of the run: actor's rate falls to 0
    # last fraction of the run over which the exported actor is the running mean
    # of the actor's weights (`jaxpole.rl.train.exported_actor`); 0: the last actor
    actor_average: float = 0.0
    privileged_critic: bool = False  # the critic also sees the plant (asymmetric)
    mirror: bool = False  # critic batches half mirrored: (x, theta, F) -> (-x, ...)
    # exploration (Eq. 39)
    noise: str = "ou"
    noise_sigma: float = 0.3  # in normalised action units (x 6 N)
    per_env_noise: bool = False  # a fixed ladder of noise scales 1 ... 0.1 over envs
    env: EnvConfig = EnvConfig()

    def __post_init__(self):
        if isinstance(self.hidden, list):
            object.__setattr__(self, "hidden", tuple(self.hidden))
        if isinstance(self.env, dict):
            object.__setattr__(self, "env", _make(EnvConfig, self.env, "env."))
        self.validate()

    def validate(self) -> TrainConfig:
        def bad(name, allowed):
            _bad("TrainConfig", name, getattr(self, name), allowed)

        if self.task not in TASKS:
            bad("task", f"must be one of {TASKS}")
        if self.noise not in NOISES:
            bad("noise", f"must be one of {NOISES}")
        for name in ("num_envs", "iterations", "chunk_iterations", "updates_per_step",
                     "buffer_size", "batch_size", "n_step", "policy_delay"):
            v = getattr(self, name)
            if not _is_int(v) or v <= 0:
                bad(name, "must be a positive int")
        if not _is_int(self.warmup_steps) or self.warmup_steps < 0:
            bad("warmup_steps", "must be an int >= 0")
        if not _is_real(self.actor_cooldown) or not 0 <= self.actor_cooldown < 1:
            bad("actor_cooldown", "must be a fraction of the iterations in [0, 1)")
        if not _is_real(self.actor_average) or not 0 <= self.actor_average <= 1:
            bad("actor_average", "must be a fraction of the iterations in [0, 1]")
        if (not isinstance(self.hidden, tuple) or not self.hidden
                or not all(_is_int(h) and h > 0 for h in self.hidden)):
            bad("hidden", "must be a non-empty list of positive ints")
        for name in ("twin_critic", "layer_norm", "privileged_critic", "mirror",
                     "per_env_noise"):
            if not isinstance(getattr(self, name), bool):
                bad(name, "must be true or false")
        for name in ("gamma", "tau", "actor_lr", "critic_lr", "target_noise",
                     "noise_sigma"):
            if not _is_real(getattr(self, name)):
                bad(name, "must be a finite number")
        if not 0.0 <= self.gamma <= 1.0:
            bad("gamma", "must lie in [0, 1]")
        if not 0.0 < self.tau <= 1.0:
            bad("tau", "must lie in (0, 1]")
        for name in ("actor_lr", "critic_lr"):
            if getattr(self, name) <= 0:
                bad(name, "must be > 0")
        for name in ("target_noise", "noise_sigma"):
            if getattr(self, name) < 0:
                bad(name, "must be >= 0")
        if self.updates_per_step % self.policy_delay:
            bad("policy_delay", f"must divide updates_per_step = "
                f"{self.updates_per_step} (one actor update per {self.policy_delay} "
                "critic updates)")
        if self.batch_size > self.buffer_size:
            bad("batch_size", f"must be <= buffer_size = {self.buffer_size}")
        if self.num_envs > self.buffer_size:
            bad("num_envs", f"must be <= buffer_size = {self.buffer_size} (one "
                "collection step must fit in the buffer)")
        if self.iterations % self.chunk_iterations:
            bad("iterations", f"must be a multiple of chunk_iterations = "
                f"{self.chunk_iterations}")
        # a run that could never update (it would train nothing and exit 0): the
        # buffer must reach max(warmup_steps, batch_size) transitions, and within
        # the run (n-step transitions start after n_step - 1 iterations)
        if self.warmup_steps > self.buffer_size:
            bad("warmup_steps", f"must be <= buffer_size = {self.buffer_size} (the "
                "buffer never holds more; no update would ever run)")
        ready = max(self.warmup_steps, self.batch_size)
        stored = max(self.iterations - self.n_step + 1, 0) * self.num_envs
        if stored < ready:
            bad("iterations", f"is too short: its {stored} stored transitions "
                f"(iterations - n_step + 1 = {self.iterations - self.n_step + 1} "
                f"times num_envs = {self.num_envs}) never reach max(warmup_steps, "
                f"batch_size) = {ready}, so no update would ever run; raise "
                "iterations or num_envs, or lower warmup_steps")
        if not isinstance(self.env, EnvConfig):
            bad("env", "must be an EnvConfig or a dict of its fields")
        if self.env.hanging_starts and self.task != "swingup":
            _bad("TrainConfig", "env.hanging_starts", self.env.hanging_starts,
                 "must be 0 for the balance task (its episodes start near upright)")
        return self

    @property
    def num_chunks(self) -> int:
        return self.iterations // self.chunk_iterations

    @property
    def total_env_steps(self) -> int:
        return self.iterations * self.num_envs

    def static_key(self) -> tuple:
        """The fields that shape the compiled chunk (everything but the traced
        rates and the run length): equal keys (and balancers of one architecture,
        `jaxpole.rl.envs.Balancer`, or none), one program."""
        traced = ("gamma", "tau", "actor_lr", "critic_lr", "target_noise",
                  "noise_sigma", "iterations", "actor_cooldown")
        d = self.to_dict()
        return tuple(sorted((k, json.dumps(v, sort_keys=True))
                            for k, v in d.items() if k not in traced))

    def replace(self, **changes) -> TrainConfig:
        """A copy with ``changes``; ``env`` may be a dict of `EnvConfig` changes."""
        if isinstance(changes.get("env"), dict):
            changes["env"] = dataclasses.replace(self.env, **changes["env"])
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["hidden"] = list(self.hidden)
        d["env"] = self.env.to_dict()
        return d

    def flat_dict(self) -> dict[str, Any]:
        """`to_dict` with the env's fields as ``env.FIELD`` (the names ``--set``
        takes): one level, for comparing two configs field by field."""
        d = self.to_dict()
        env = d.pop("env")
        return {**d, **{f"env.{k}": v for k, v in env.items()}}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        """From JSON-like values; unknown fields (also inside ``env``) are refused."""
        if not isinstance(d, dict):
            raise ValueError(f"a TrainConfig must be a JSON object, got {d!r}")
        return _make(cls, d, "")

    @classmethod
    def load(cls, path: str) -> TrainConfig:
        """Read a JSON config file (keys are `TrainConfig` fields, ``env`` an
        object of `EnvConfig` fields)."""
        try:
            with open(path) as f:
                d = json.load(f)
        except json.JSONDecodeError as err:
            raise ValueError(f"config file {path!r} is not valid JSON: {err}") from None
        return cls.from_dict(d)


def _make(cls, d: dict, prefix: str):
    if not isinstance(d, dict):
        raise ValueError(f"{prefix.rstrip('.') or 'config'} must be a JSON object of "
                         f"{cls.__name__} fields, got {d!r}")
    known = [f.name for f in dataclasses.fields(cls)]
    if cls is EnvConfig and "handover" in d:
        raise ValueError(
            f"{prefix}handover = {d['handover']!r} is not a config field: a swing-up "
            "run's balancer is given beside the config (`jaxpole train --balancer "
            "PREFIX`, `make_train(config, balancer=load_balancer(PREFIX))`)")
    unknown = sorted(set(d) - set(known))
    if unknown:
        raise ValueError(
            f"unknown {cls.__name__} field(s) {[prefix + u for u in unknown]}; "
            f"known: {[prefix + k for k in known]}"
        )
    if prefix == "" and isinstance(d.get("env"), dict):
        d = dict(d, env=_make(EnvConfig, d["env"], "env."))
    return cls(**d)


def paper_config(task: str = "swingup", **changes) -> TrainConfig:
    """Table 2 as written: one critic, OU noise, Eq. (40)/(41), no stabilisers,
    the paper's sensor noise (variance 0.01) in training; ``changes`` as in
    `TrainConfig.replace`."""
    return TrainConfig(task=task).replace(**changes)
