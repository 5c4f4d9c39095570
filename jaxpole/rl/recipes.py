"""The registry of training recipes: each the paper's Table 2 plus its departures.

A `Recipe` is written once, as `jaxpole.rl.config.paper_config` (Table 2 as
written) for each agent, the run lengths, and the departures from the paper, each
a `Departure` ``(field, value, reason)`` with a one-line reason. ``field`` names a
`TrainConfig` field (``env.FIELD`` an `EnvConfig` one) of one agent, or, under
``"pair"``, how `jaxpole.rl.pair.train_pair` trains the two agents together
(`PAIR_FIELDS`: ``handover``, ``lag``). Everything else is derived from it: the two
`TrainConfig` s (`Recipe.configs`), the report's list of departures
(`jaxpole.experiments.report`), the ablation's rows (`Recipe.ablation_rows`,
``eval/rl_ablation.py``: each departure set back to the paper's value).

Recipes (`RECIPES`, by name; `get` resolves a name, `DEFAULT` is every entry
point's default):

* ``"paper"``: Table 2 as written, each agent for the paper's episode counts
  (Sec. 4.4: 1000 swing-up and 500 balancing episodes of 10 s over 256
  environments), the two agents trained apart;
* ``"shipped"`` (the default; alias ``"short"``): the recipe of the shipped pair
  (``jaxpole/policies``) and of ``make study``; `Recipe.configs` are the configs
  that trained it.

Entry points: `jaxpole.rl.pair.train_pair` (``recipe=``), ``jaxpole train
--recipe NAME --task TASK``, ``python -m jaxpole.rl.pair_cli SEED OUT --recipe NAME``,
``jaxpole study --budget NAME``, ``train/train_pair.sh``,
``benchmarks/bench_train.py --recipe NAME``, ``eval/rl_ablation.py --recipe NAME``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from jaxpole.plant import LAB_NOISE_STD
from jaxpole.rl.config import TASKS, TrainConfig, paper_config

# How train_pair trains the two agents, as the paper did: the swing-up agent alone
# (no hand-over to the balancer in training); `lag` (chunks of the balancer's run
# before the swing-up run starts) None: after the balancer's end.
PAIR_FIELDS: Mapping[str, Any] = {"handover": False, "lag": None}
AGENTS = (*TASKS, "pair")
# Sec. 4.4: "swing-up and balancing DDPG agents for 1000 episodes, 500 episodes each"
PAPER_EPISODES = {"swingup": 1000, "balance": 500}


@dataclasses.dataclass(frozen=True)
class Departure:
    """One departure of a recipe from the paper.

    Attributes:
      field: a `TrainConfig` field, ``env.FIELD`` an `EnvConfig` one (or, in a
        recipe's ``"pair"`` departures, one of `PAIR_FIELDS`).
      value: the recipe's value (JSON-like: lists for tuples, dicts for
        ``env.start``).
      reason: one line: why the recipe departs there.
      revert_with: fields set back to the paper's value together with ``field``
        in its ablation row, where the paper's value of ``field`` is valid only
        with theirs (e.g. one update per step needs policy delay 1).
    """

    field: str
    value: Any
    reason: str
    revert_with: tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True)
class Recipe:
    """A named recipe (module docstring).

    Attributes:
      name: its name in `RECIPES`.
      summary: one line: what it is for.
      lengths: per agent, the loop's fields ``{"iterations": ..,
        "chunk_iterations": ..}`` (the run's length, not a departure).
      departures: per agent (``"swingup"``, ``"balance"``) and ``"pair"``, the
        `Departure` s from the paper, in the order they are listed.
    """

    name: str
    summary: str
    lengths: Mapping[str, Mapping[str, int]]
    departures: Mapping[str, tuple[Departure, ...]] = dataclasses.field(
        default_factory=dict)

    def __post_init__(self):
        unknown = sorted(set(self.departures) - set(AGENTS))
        if unknown or set(self.lengths) != set(TASKS):
            raise ValueError(f"recipe {self.name!r}: departures are per agent "
                             f"{AGENTS}, lengths per task {TASKS}; got "
                             f"{sorted(self.departures)} / {sorted(self.lengths)}")
        for agent, deps in self.departures.items():
            for d in deps:
                if not d.reason.strip() or "\n" in d.reason:
                    raise ValueError(f"recipe {self.name!r}: {agent} departure "
                                     f"{d.field!r} needs a one-line reason")
                if agent == "pair" and d.field not in PAIR_FIELDS:
                    raise ValueError(f"recipe {self.name!r}: pair departure "
                                     f"{d.field!r} is not one of "
                                     f"{tuple(PAIR_FIELDS)}")
        self.configs()  # every departure names a field and a valid value

    def config(self, task: str) -> TrainConfig:
        """The ``task`` agent's `TrainConfig`: `paper_config` with the lengths and
        the departures."""
        if task not in TASKS:
            raise ValueError(f"task must be one of {TASKS}, got {task!r}")
        fields = dict(paper_config(task).to_dict(), **self.lengths[task])
        for d in self.departures.get(task, ()):
            if d.field.startswith("env."):
                fields["env"][d.field[4:]] = d.value
            else:
                fields[d.field] = d.value
        return TrainConfig.from_dict(fields)  # unknown fields refused, by name

    def configs(self) -> dict[str, TrainConfig]:
        """``{"swingup": TrainConfig, "balance": TrainConfig}``."""
        return {task: self.config(task) for task in TASKS}

    def pair(self) -> dict[str, Any]:
        """How `train_pair` trains the two: `PAIR_FIELDS` with the departures."""
        return dict(PAIR_FIELDS, **{d.field: d.value
                                    for d in self.departures.get("pair", ())})

    def ablation_rows(self, agent: str) -> dict[str, dict[str, Any]]:
        """``{row: changes}`` for ``agent`` (``"swingup"``: its departures and the
        pair's; ``"balance"``: its own): ``"recipe"`` (no change) and one row per
        departure, named by its field, setting it (and its ``revert_with``) back
        to the paper's value. A config row's changes are `TrainConfig.replace`'s
        (``env`` a dict), a pair row's ``{"pair": {field: value}}``."""
        if agent not in TASKS:
            raise ValueError(f"agent must be one of {TASKS}, got {agent!r}")
        paper = paper_config(agent).flat_dict()
        rows: dict[str, dict[str, Any]] = {"recipe": {}}
        for d in self.departures.get(agent, ()):
            changes: dict[str, Any] = {}
            for name in (d.field, *d.revert_with):
                if name.startswith("env."):
                    changes.setdefault("env", {})[name[4:]] = paper[name]
                else:
                    changes[name] = paper[name]
            rows[d.field] = changes
        if agent == "swingup":
            for d in self.departures.get("pair", ()):
                rows["pair." + d.field] = {"pair": {d.field: PAIR_FIELDS[d.field]}}
        return rows


def _paper_lengths() -> dict[str, dict[str, int]]:
    """Each agent for its `PAPER_EPISODES` of 10 s at Table 2's environments:
    ``iterations = episodes x steps per episode / num_envs`` in whole chunks
    (swing-up 2000, balance 1000 iterations of 256 environments)."""
    from jaxpole.env import CartPole

    steps = CartPole().max_steps_in_episode
    out = {}
    for task in TASKS:
        c = paper_config(task)
        chunks = max(1, round(PAPER_EPISODES[task] * steps
                              / (c.num_envs * c.chunk_iterations)))
        out[task] = {"iterations": chunks * c.chunk_iterations,
                     "chunk_iterations": c.chunk_iterations}
    return out


# Departures both shipped agents make (TD3's stabilisers and the loop's rates); the
# figures are the ablation's (`Recipe.ablation_rows`): the mean lab success of
# three seeds with the paper's value instead.
_SHARED = (
    Departure("updates_per_step", 8, "8 updates per collection step: with Table 2's "
              "one (6000 updates instead of 48000) the swing-up agent scores 8 %",
              revert_with=("policy_delay",)),
    Departure("warmup_steps", 5000, "the updates start after 5000 transitions: "
              "with 10000 the balancer scores 96 % instead of 99 %"),
    Departure("batch_size", 256, "with batches of 128 the swing-up agent scores "
              "49 %"),
    Departure("tau", 5e-3, "target networks follow faster: with 1e-3 the swing-up "
              "agent scores 64 % and the balancer 55 % behind the filter"),
    Departure("actor_lr", 3e-4, "with the actor's rate at 1e-4 the swing-up "
              "agent scores 77 %"),
    Departure("twin_critic", True, "clipped double Q (TD3): with one critic the "
              "swing-up agent scores 87 % and the balancer 76 % behind the filter"),
    Departure("layer_norm", True, "layer norm before each hidden ReLU: without it "
              "the balancer scores 95 % instead of 99 %"),
    Departure("target_noise", 0.2, "target-policy smoothing (TD3): without it the "
              "balancer scores 68 % behind the filter"),
    Departure("n_step", 3, "3-step returns: with 1-step ones the swing-up agent "
              "scores 72 % and the balancer 82 %"),
    Departure("policy_delay", 2, "the actor and targets every second critic update "
              "(TD3): as good as every update, and half the actor's updates"),
    Departure("per_env_noise", True, "a fixed ladder of noise scales 1 ... 0.1 over "
              "the environments: without it the swing-up agent scores 87 %"),
    Departure("env.noise_variance", 0.0, "exact observations in training: with Sec. "
              "4.3's noise the swing-up agent scores 70 % and the balancer 4 %"),
)


def _shared(**reasons: str) -> tuple[Departure, ...]:
    """`_SHARED` with the reasons of the fields named in ``reasons`` replaced."""
    return tuple(dataclasses.replace(d, reason=reasons.get(d.field, d.reason))
                 for d in _SHARED)


_SHIPPED = Recipe(
    name="shipped",
    summary="the shipped pair's recipe (make study): the balancer and, side by "
            "side with it, the swing-up agent behind it",
    lengths={"swingup": {"iterations": 6000, "chunk_iterations": 500},
             "balance": {"iterations": 5000, "chunk_iterations": 500}},
    departures={
        "swingup": (
            Departure("num_envs", 1024, "an iteration costs about what it costs in "
                      "32 environments (the updates dominate) and the actor learns "
                      "in a third of the iterations"),
            *_SHARED,
            Departure("gamma", 0.99, "the swing-up takes seconds: with Table 2's "
                      "0.95 the agent scores 18 %"),
            Departure("noise_sigma", 0.5, "wider OU exploration: with 0.3 the "
                      "swing-up agent scores 78 %"),
            Departure("actor_cooldown", 0.25, "the actor's rate falls to 0 over the "
                      "last quarter of the run, so the last actor settles instead of "
                      "oscillating"),
            Departure("actor_average", 0.25, "the exported actor is the mean of "
                      "its weights over the cool-down, where the last one drifts: "
                      "the last actor reaches 95 % behind the filter on 2 of 5 "
                      "seeds, the mean on 4 of 5"),
            Departure("privileged_critic", True, "the critic also sees the plant's "
                      "parameters (asymmetric): with observations only 71 %"),
            Departure("mirror", True, "the critic learns from mirrored batches too "
                      "(the plant's symmetry): fewer falls after the hand-over"),
            Departure("env.obs_history", 4, "the actor sees the last 4 observations "
                      "(velocities from differences): with one frame 75 %"),
            Departure("env.start", {"theta": [-3.14159, 3.14159],
                                    "theta_dot": [-1.0, 1.0]},
                      "exploring starts (theta anywhere): from Sec. 5.3.1's hanging "
                      "starts the agent scores 79 %"),
            Departure("env.hanging_starts", 0.2, "a fifth of the episodes from the "
                      "hanging rest: the critic learns that a push weaker than the "
                      "friction leaves the cart there"),
            Departure("env.substeps", 20, "the training plant at 1 ms (RK4), the "
                      "step the pair is scored at: trained at 10 ms, 4 of 5 seeds "
                      "reach 97 % with lab sensing, at 1 ms 5 of 5"),
        ),
        "balance": (
            Departure("num_envs", 32, "32 environments of 8 updates each: the "
                      "balancer learns within 5000 iterations, beside the swing-up "
                      "run"),
            *_shared(
                updates_per_step="kept for the pair: with one update per step the "
                "balancer alone scores as well, and the swing-up agents trained "
                "beside it fail more often",
                per_env_noise="kept for the pair: without the ladder the balancer "
                "alone scores as well, and the swing-up agents trained beside it "
                "fail more often"),
            Departure("actor_cooldown", 0.2, "the actor's rate falls to 0 over the "
                      "last fifth of the run, so the last actor settles"),
            Departure("noise", "gaussian", "Gaussian exploration noise: the balancer "
                      "acts near one state, where OU noise's drift adds nothing"),
            Departure("env.sensor_noise_std", list(LAB_NOISE_STD), "the lab rig's "
                      "sensor noise on the measured state, so that the balancer "
                      "holds the pole with the rig's noisy velocities"),
            Departure("env.start", {"x": [-0.15, 0.15], "x_dot": [-0.5, 0.5]},
                      "a wider cart start: the swing-up agent delivers the pole "
                      "near the rail's ends, where a narrower balancer hit the "
                      "rail"),
            Departure("env.substeps", 20, "the training plant at 1 ms (RK4), the "
                      "step the pair is scored at, as for the swing-up agent"),
        ),
        "pair": (
            Departure("handover", True, "the swing-up agent trains with the balancer "
                      "acting at |theta| < 0.17 rad, so it learns to deliver the pole "
                      "where the balancer holds it"),
            Departure("lag", 2, "the swing-up run starts 2 chunks after the "
                      "balancer's and trains beside it, behind the balancer of each "
                      "chunk: both agents in 3.3 min instead of 5.5"),
        ),
    },
)

_PAPER = Recipe(
    name="paper",
    summary="Table 2 as written, at the paper's episode counts, the two agents "
            "trained apart",
    lengths=_paper_lengths(),
)

RECIPES: Mapping[str, Recipe] = {r.name: r for r in (_SHIPPED, _PAPER)}
DEFAULT = "shipped"
# older names of a recipe, accepted by `get`
ALIASES: Mapping[str, str] = {"short": "shipped"}
NAMES = (*RECIPES, *ALIASES)


def get(name: str = DEFAULT) -> Recipe:
    """The recipe named ``name`` (or an alias of it). Raises ``ValueError`` naming
    the recipes there are."""
    recipe = RECIPES.get(ALIASES.get(name, name)) if isinstance(name, str) else None
    if recipe is None:
        raise ValueError(f"recipe {name!r} is unknown: choose one of {NAMES}")
    return recipe


def pair_configs(name: str = DEFAULT) -> dict[str, TrainConfig]:
    """``get(name).configs()``: the recipe's ``{"swingup": .., "balance": ..}``."""
    return get(name).configs()
