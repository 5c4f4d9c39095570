"""Environment steps per second of `jaxpole.env` (the core and each wrapper) beside
gymnax's CartPole-v1 and Pendulum-v1 in the same process (when gymnax is installed):
``--envs`` environments (default 4096) under vmap, ``--steps`` steps (500) of random
actions in one jitted ``lax.scan``, auto-reset included.

    .venv/bin/python benchmarks/bench_env.py [--envs 4096] [--steps 500] \\
        [--repeats 3] [--only core,filter] [--json out]

Compile time is reported apart (the first call); steady state is the median of
``--repeats`` rounds of one call per case (wall), and beside it the median process
CPU time per call, the steadier figure on a shared machine. Every figure's
baseline is gymnax CartPole-v1 (ratio > 1: faster than gymnax), or the core where
gymnax is missing.
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import jax.numpy as jnp
from common import device_report, entry, write_json

from jaxpole import env as E

# the hand-over's balancer as data (in the params, as the trainer's): a linear
# feedback on [x, x_dot, sin th, cos th, th_dot], force [N] = gains . obs
_GAINS = jnp.array([-2.0, -1.0, -20.0, 0.0, -2.0])


def _balancer(gains, obs):
    return gains @ obs


def jaxpole_envs():
    core = E.CartPole("swingup")
    return {
        "core": core,
        "noise": E.ObservationNoise(core),
        "state_noise": E.ObservationNoise(core, space="state"),
        "history3": E.ObservationHistory(core, 3),
        "handover": E.Handover(core, _balancer, _GAINS),
        "filter": E.FilteredObservation(core),
    }


def make_run(reset, step, sample_action, n_envs, n_steps):
    """``run(key) -> total reward`` (blocks nothing; jitted by the caller)."""
    def run(key):
        k0, k1 = jax.random.split(key)
        obs, state = jax.vmap(reset)(jax.random.split(k0, n_envs))

        def body(state, k):
            ka, ks = jax.random.split(k)
            action = sample_action(ka, n_envs)
            out = jax.vmap(step)(jax.random.split(ks, n_envs), state, action)
            return out[1], jnp.sum(out[2])

        state, rewards = jax.lax.scan(body, state, jax.random.split(k1, n_steps))
        return jnp.sum(rewards)

    return jax.jit(run)


def _uniform_force(limit):
    return lambda k, n: jax.random.uniform(k, (n,), minval=-limit, maxval=limit)


def cases(n_envs, n_steps, only):
    out = {}
    for name, env in jaxpole_envs().items():
        p = env.default_params
        out[f"jaxpole_{name}"] = make_run(
            lambda k, env=env, p=p: env.reset(k, p),
            lambda k, s, a, env=env, p=p: env.step(k, s, a, p),
            _uniform_force(6.0), n_envs, n_steps)
    try:
        import gymnax
    except ImportError:
        gymnax = None
    if gymnax is not None:
        for gname, sample in (
            ("CartPole-v1", lambda k, n: jax.random.randint(k, (n,), 0, 2)),
            ("Pendulum-v1", lambda k, n: jax.random.uniform(k, (n, 1), minval=-2.0,
                                                            maxval=2.0)),
        ):
            genv, gp = gymnax.make(gname)
            out[f"gymnax_{gname}"] = make_run(
                lambda k, genv=genv, gp=gp: genv.reset(k, gp),
                lambda k, s, a, genv=genv, gp=gp: genv.step(k, s, a, gp),
                sample, n_envs, n_steps)
    if only:
        keep = {"gymnax_CartPole-v1", "jaxpole_core"}
        out = {k: v for k, v in out.items()
               if k in keep or k.removeprefix("jaxpole_") in only}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only", default="", help="comma-separated jaxpole envs")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    only = {s for s in args.only.split(",") if s}
    print(device_report())
    n = args.envs * args.steps
    rates, compile_s, cpu = {}, {}, {}
    runs = cases(args.envs, args.steps, only)
    for name, run in runs.items():
        start = time.perf_counter()
        jax.block_until_ready(run(jax.random.key(0)))
        compile_s[name] = time.perf_counter() - start
    # rounds of one call per case, so that a change of load hits every case alike
    walls = {name: [] for name in runs}
    cpus = {name: [] for name in runs}
    for r in range(args.repeats):
        for name, run in runs.items():
            w0, c0 = time.perf_counter(), time.process_time()
            jax.block_until_ready(run(jax.random.key(1 + r)))
            walls[name].append(time.perf_counter() - w0)
            cpus[name].append(time.process_time() - c0)
    for name in runs:
        rates[name] = n / statistics.median(walls[name])
        cpu[name] = statistics.median(cpus[name])
        print(f"{name:28s} {rates[name] / 1e6:7.2f} M steps/s wall, "
              f"{n / cpu[name] / 1e6:7.2f} M per CPU-second  "
              f"(first call {compile_s[name]:.1f} s)", flush=True)
    base = "gymnax_CartPole-v1" if "gymnax_CartPole-v1" in rates else "jaxpole_core"
    entries = []
    for name, rate in rates.items():
        if name == base:
            continue
        e = entry(f"env_steps_{name}_B{args.envs}", rate, "steps/s", base, rates[base])
        e["compile_s"] = compile_s[name]
        # per CPU-second of this process: steadier than wall time on a shared host
        e["cpu_ratio"] = cpu[base] / cpu[name]
        entries.append(e)
        print(f"{name:28s} ratio to {base}: {e['ratio']:.2f} wall, "
              f"{e['cpu_ratio']:.2f} CPU")
    write_json(args.json, entries)
    return entries


if __name__ == "__main__":
    main()
