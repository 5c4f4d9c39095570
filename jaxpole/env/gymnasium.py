"""The cart-pole tasks as Gymnasium environments (optional extra
``jaxpole[gymnasium]``): NumPy in and out, ``render()`` to RGB arrays, and a vector
env over the jitted batch.

    import gymnasium as gym
    import jaxpole.env.gymnasium  # registers the ids
    env = gym.make("jaxpole/CartPoleSwingUp-v0", render_mode="rgb_array")
    # without the import: gym.make("jaxpole.env.gymnasium:jaxpole/CartPoleSwingUp-v0")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    envs = gym.make_vec("jaxpole/CartPoleBalance-v0", num_envs=1024,
                        vectorization_mode="vector_entry_point")

* Observation: ``float32 (obs,)`` (Box bounds: float32's largest finite value), the
  five features plus the paper's Gaussian noise (variance ``noise_variance``,
  default 0.01; 0 for exact features), or the observation of a given `jaxpole.env`
  environment ``env``.
* Action: ``float32 (1,)`` in [-1, 1], the force ``a * force_limit`` (6 N); outside
  values are clipped. A NaN action terminates the episode (``info["nonfinite"]``).
* The time limit (10 s, 500 steps) truncates; ``reset(seed=)`` seeds a JAX key from
  Gymnasium's ``np_random``, so a seed gives the same episode bit for bit.
* Stepping after the episode ended (``terminated`` or ``truncated``) without
  ``reset()`` carries on but warns once through ``gymnasium.logger.warn``, as
  Gymnasium's own CartPole does (the steps are undefined behaviour).
* Both environments pickle (and deep-copy): the state, key and ``np_random`` travel,
  the jitted functions are rebuilt, so the copy continues the episode bit for bit.
* `CartPoleVectorEnv`: ``num_envs`` environments in one jitted ``vmap`` step, with
  the core's same-step auto-reset (``metadata["autoreset_mode"]`` is ``SAME_STEP``;
  ``info["final_obs"]`` and its mask ``info["_final_obs"]`` where an episode ended).
"""

from __future__ import annotations

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from jaxpole.env.core import CartPole, Environment
from jaxpole.env.wrappers import ObservationNoise
from jaxpole.plant import PAPER_NOISE_VARIANCE

IDS = {"jaxpole/CartPoleSwingUp-v0": "swingup", "jaxpole/CartPoleBalance-v0": "balance"}
# the info entries passed to Gymnasium (scalars per environment)
INFO_KEYS = ("episode_return", "episode_length", "success", "nonfinite", "force")


def _build(task, env, noise_variance, core_kwargs):
    if env is None:
        env = CartPole(task, **core_kwargs)
        if noise_variance:
            env = ObservationNoise(env, variance=noise_variance)
    elif not isinstance(env, Environment):
        raise TypeError(f"env must be a jaxpole.env Environment, got {type(env)}")
    return env


def _observation_space(env):
    """Unbounded in effect (Gaussian noise has no bound), written as float32's
    largest finite value, as Gymnasium's checker asks for finite limits."""
    big = np.finfo(np.float32).max
    return spaces.Box(-big, big, (env.observation_size,), np.float32)


def _action(action, n=None) -> np.ndarray:
    a = np.asarray(action)
    want = (1,) if n is None else (n, 1)
    if a.shape != want and not (n is None and a.shape == ()) and not (
            n is not None and a.shape == (n,)):
        raise ValueError(f"action must have shape {want}, got {a.shape}")
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise TypeError(f"action must be a real number array, got dtype {a.dtype}")
    return np.clip(a.astype(np.float32).reshape(-1), -1.0, 1.0)


class _PicklesWithoutJit:
    """Pickling for an env holding jitted ``_reset`` / ``_step``: they are left out
    and rebuilt by ``_jit()`` on load (jitted functions do not pickle)."""

    def __getstate__(self):
        state = dict(self.__dict__)
        del state["_reset"], state["_step"]
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._jit()


class CartPoleEnv(_PicklesWithoutJit, gym.Env):
    """One cart-pole as a Gymnasium ``Env`` (module docstring).

    Args:
      task: ``"swingup"`` or ``"balance"`` (ignored with ``env``).
      render_mode: None or ``"rgb_array"``.
      noise_variance: observation noise (Sec. 4.3; 0 = exact features).
      env: optional `jaxpole.env` environment (a wrapper chain) to expose instead.
      core_kwargs: ``episode_seconds``, ``dt``, ``substeps`` of `CartPole`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, task: str = "swingup", render_mode: str | None = None,
                 noise_variance: float = PAPER_NOISE_VARIANCE,
                 env: Environment | None = None, **core_kwargs):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(
                f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.env = _build(task, env, noise_variance, core_kwargs)
        self.render_mode = render_mode
        self.params = self.env.default_params
        self.metadata = {**self.metadata,
                         "render_fps": int(round(1.0 / self.env.unwrapped.dt))}
        self.observation_space = _observation_space(self.env)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self._force_limit = float(self.params.base.force_limit)
        self._jit()
        self._key = None
        self._state = None
        self._ended = None  # "terminated" / "truncated" once the episode ended
        self._warned = False

    def _jit(self):
        self._reset = jax.jit(self.env.reset_env)
        self._step = jax.jit(self.env.step_env)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._key = jax.random.key(int(self.np_random.integers(0, 2**31 - 1)))
        self._key, k = jax.random.split(self._key)
        obs, self._state = self._reset(k, self.params)
        self._ended, self._warned = None, False
        return np.asarray(obs, np.float32), {}

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        force = _action(action)[0] * self._force_limit
        if self._ended is not None and not self._warned:
            gym.logger.warn(
                f"You are calling 'step()' even though this environment has already "
                f"returned {self._ended} = True. You should always call 'reset()' "
                f"once you receive '{self._ended} = True' -- any further steps are "
                "undefined behavior.")
            self._warned = True
        self._key, k = jax.random.split(self._key)
        obs, self._state, reward, term, trunc, info = self._step(
            k, self._state, jnp.float32(force), self.params)
        info = {key: np.asarray(info[key]).item() for key in INFO_KEYS}
        term, trunc = bool(term), bool(trunc)
        if self._ended is None and (term or trunc):
            self._ended = "terminated" if term else "truncated"
        return np.asarray(obs, np.float32), float(reward), term, trunc, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._state is None:
            raise RuntimeError("call reset() before render()")
        core = self.env.core_state(self._state)
        return render_rgb(np.asarray(core.state, float),
                          float(core.plant.rail_half_length),
                          float(core.plant.pole_com))


def render_rgb(state, rail_half_length=0.2, pole_com=0.22, size=(240, 400)):
    """An RGB picture ``(H, W, 3) uint8`` of the rail (grey, with its end stops),
    the cart (blue box at ``x``) and the pole (brown, length ``2 l``, ``theta`` from
    upright, clockwise positive as Eq. (4)), drawn with NumPy."""
    h, w = size
    img = np.full((h, w, 3), 255, np.uint8)
    span = 2.0 * (rail_half_length + 2 * pole_com + 0.05)  # metres across
    scale = min(w / span, (h / 2 - 4) / (2 * pole_com + 0.01))  # [px / m]
    span = w / scale
    cx0, cy = w / 2, h / 2

    def px(x, y):
        return cx0 + x * scale, cy - y * scale

    yy, xx = np.mgrid[0:h, 0:w]

    def segment(p, q, width, colour):
        (x1, y1), (x2, y2) = p, q
        dx, dy = x2 - x1, y2 - y1
        t = np.clip(((xx - x1) * dx + (yy - y1) * dy) / max(dx * dx + dy * dy, 1e-9),
                    0, 1)
        d2 = (xx - x1 - t * dx) ** 2 + (yy - y1 - t * dy) ** 2
        img[d2 <= (width / 2) ** 2] = colour

    segment(px(-rail_half_length, 0), px(rail_half_length, 0), 3, (120, 120, 120))
    for end in (-rail_half_length, rail_half_length):
        segment(px(end, -0.03), px(end, 0.03), 3, (60, 60, 60))
    x, theta = float(np.clip(state[0], -span / 2, span / 2)), float(state[2])
    cw, ch = 0.08 * scale, 0.04 * scale
    ux, uy = px(x, 0)
    img[int(max(uy - ch / 2, 0)):int(uy + ch / 2),
        int(max(ux - cw / 2, 0)):int(max(ux + cw / 2, 0))] = (40, 90, 200)
    tip = px(x + 2 * pole_com * np.sin(theta), 2 * pole_com * np.cos(theta))
    segment((ux, uy), tip, 5, (150, 90, 40))
    return img


class CartPoleVectorEnv(_PicklesWithoutJit, VectorEnv):
    """``num_envs`` cart-poles in one jitted, vmapped step (same-step auto-reset).

    Args as `CartPoleEnv`, plus ``num_envs``. Actions ``(num_envs, 1)`` (or
    ``(num_envs,)``) in [-1, 1]; observations ``(num_envs, obs)`` float32.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, task: str = "swingup",
                 noise_variance: float = PAPER_NOISE_VARIANCE,
                 env: Environment | None = None, render_mode: str | None = None,
                 **core_kwargs):
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        if render_mode is not None:
            raise ValueError("CartPoleVectorEnv does not render")
        self.env = _build(task, env, noise_variance, core_kwargs)
        self.num_envs = num_envs
        self.params = self.env.default_params
        self._force_limit = float(self.params.base.force_limit)
        self.single_observation_space = _observation_space(self.env)
        self.single_action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.observation_space = gym.vector.utils.batch_space(
            self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(
            self.single_action_space, num_envs)
        self._jit()
        self._key = None
        self._state = None

    def _jit(self):
        env_ = self.env
        self._reset = jax.jit(lambda keys, p: jax.vmap(env_.reset, (0, None))(keys, p))
        self._step = jax.jit(
            lambda keys, s, a, p: jax.vmap(env_.step, (0, 0, 0, None))(keys, s, a, p))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None or self._key is None:
            self._key = jax.random.key(int(self._np_random.integers(0, 2**31 - 1)))
        self._key, k = jax.random.split(self._key)
        obs, self._state = self._reset(jax.random.split(k, self.num_envs), self.params)
        return np.asarray(obs, np.float32), {}

    def step(self, actions):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        force = _action(actions, self.num_envs) * self._force_limit
        self._key, k = jax.random.split(self._key)
        obs, self._state, reward, term, trunc, info = self._step(
            jax.random.split(k, self.num_envs), self._state, jnp.asarray(force),
            self.params)
        done = np.asarray(term | trunc)
        out = {key: np.asarray(info[key]) for key in INFO_KEYS}
        out["final_obs"] = np.asarray(info["final_obs"], np.float32)
        out["_final_obs"] = done
        return (np.asarray(obs, np.float32), np.asarray(reward, np.float32),
                np.asarray(term), np.asarray(trunc), out)


def register() -> None:
    """Register `IDS` with Gymnasium (done on import of this module)."""
    for env_id, task in IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(id=env_id, entry_point=f"{__name__}:CartPoleEnv",
                     vector_entry_point=f"{__name__}:CartPoleVectorEnv",
                     kwargs={"task": task}, disable_env_checker=False)


register()
