"""Training benchmarks: compile time (cold and warm cache), wall-clock to 95 % for
both agents (a recipe of `jaxpole.rl.recipes` and `paper_config`), and wall-clock
to 95 % against the number of environments.

    .venv/bin/python benchmarks/bench_train.py [--recipe NAME] [--seeds 0 1 2 3 4] \
        [--configs recipe paper] [--envs 32 256 1024 4096] [--plants 256] \
        [--cap-minutes 10] [--recipe-runs DIR ...] [--widths AxB ...] [--json out]

``--recipe`` (default `jaxpole.rl.recipes.DEFAULT`) is the recipe benchmarked.

* **compile**: the recipe's balance chunk built and compiled in a fresh process with
  an empty persistent cache (cold), then in a second fresh process (warm: loaded
  from the cache, `jaxpole.cache.enable_compilation_cache`); tracing included.
* **time to 95 %** (per config and seed): the pair trained as
  `jaxpole.rl.train_pair` trains it (the recipe: its own schedule; `paper_config`:
  the balancer, then the swing-up agent with it in the loop, at the recipe's
  lengths), the swing-up run's
  greedy composite scored under lab sensing on ``--plants`` Table-3 plants after
  every chunk (`jaxpole.rl.driver.Validation`, key 2024, not the scoring key 123).
  The figure is `jaxpole.rl.pair.time_to_95`: the training seconds of both agents
  up to the first chunk at >= 95 % (compile and validation excluded), or "not
  reached" within the budget. The median over seeds and how many reached it are
  reported, with each run's wall time (compile and validation included).
* ``--recipe-runs DIR ...``: the recipe's times are read from runs of
  ``python -m jaxpole.rl.pair_cli SEED DIR --validate 256`` (the same validation;
  ``time_to_95_s`` in ``DIR/policy/evaluation.json``) instead of training the
  recipe again.
* ``--widths 64x64 128x128``: iterations per second of the recipe's swing-up
  chunk at those hidden widths against Table 2's (128, 200).
* ``--seeds-side-by-side``: two seeds of the recipe's swing-up chunk one after
  the other, vmapped into one program, and in two threads (the driver's way).
* **num_envs**: the recipe's swing-up agent with ``num_envs`` changed (the first
  seed only, the shipped balancer in the loop, so the balancer's time is not
  counted), stopped at its first chunk at 95 % or after ``--cap-minutes``; the
  baseline is the first of ``--envs``.

Contended machines give contended times: the load average is printed.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time

import jax
from common import device_report, entry, write_json

from jaxpole.cache import enable_compilation_cache
from jaxpole.rl import driver, recipes
from jaxpole.rl.config import paper_config
from jaxpole.rl.envs import load_balancer
from jaxpole.rl.pair import time_to_95 as pair_time_to_95_s
from jaxpole.rl.pair import train_pair
from jaxpole.rl.policy import SHIPPED
from jaxpole.rl.train import check_finite, make_train
from jaxpole.rl.validation import make_validation


def _compile_once() -> tuple[float, float]:
    """Wall and CPU seconds to build and compile the recipe's balance chunk in
    this process (CPU time: less sensitive to other jobs on the machine)."""
    enable_compilation_cache()
    cfg = recipes.get().config("balance")
    t, c = time.perf_counter(), time.process_time()
    tr = make_train(cfg)
    ts = jax.jit(tr.init)(jax.random.key(0))
    jax.jit(tr.chunk).lower(ts).compile()
    return time.perf_counter() - t, time.process_time() - c


def bench_compile() -> dict:
    """Two fresh processes sharing an empty persistent cache: cold, then warm."""
    import subprocess

    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, JAXPOLE_CACHE_DIR=cache)
        runs = [subprocess.run(
            [sys.executable, __file__, "--compile-only"], env=env, check=True,
            capture_output=True, text=True).stdout.split()[-2:] for _ in range(2)]
    (cold, cold_cpu), (warm, warm_cpu) = [[float(v) for v in r] for r in runs]
    return {"cold_s": cold, "warm_s": warm, "cold_cpu_s": cold_cpu,
            "warm_cpu_s": warm_cpu}


def pair_time_to_95(seed: int, plants: int, recipe: str, configs=None) -> dict:
    """`train_pair` with validation on ``plants`` plants: the ``recipe``
    (``configs`` None) or ``configs`` (the balancer first, then the swing-up agent
    behind the final balancer); ``{"reached_s": pair.time_to_95 or None,
    "total_s": the pair's wall time, compile and validation included}``."""
    with tempfile.TemporaryDirectory() as out:
        info = train_pair(seed, out, recipe=recipe, configs=configs, progress=False,
                          validation=driver.Validation(plants, "lab"),
                          lag="recipe" if configs is None else None)
    return {"reached_s": pair_time_to_95_s(info), "total_s": info["total_s"]}


def swingup_time_to_95(config, seed, plants, cap_s, balance_prefix, log=print):
    """Seconds of training of the swing-up agent ``config`` (``balance_prefix`` in
    the loop) until the composite reaches 95 % lab success on ``plants``
    validation plants (None if not within ``cap_s``), stopping there."""
    out = {"compile_s": 0.0, "score_s": 0.0}
    su = config
    balancer = load_balancer(balance_prefix)
    tr = make_train(su, balancer=balancer)
    score = jax.jit(make_validation(su, plants, "lab", balancer=balancer))
    t = time.perf_counter()
    ts = jax.jit(tr.init)(jax.random.key(seed))
    chunk = jax.jit(tr.chunk).lower(ts).compile()
    jax.block_until_ready(score(ts.agent.actor))
    out["compile_s"] += time.perf_counter() - t
    wall, out["reached_s"], out["curve"] = 0.0, None, []
    for _ in range(su.num_chunks):
        t = time.perf_counter()
        ts, _ = chunk(ts)
        jax.block_until_ready(ts)
        wall += time.perf_counter() - t
        t = time.perf_counter()
        s = float(score(ts.agent.actor))
        out["score_s"] += time.perf_counter() - t
        it = int(ts.iteration)
        out["curve"].append((it, round(wall, 1), s))
        log(f"  swingup it {it}: lab success {s:.3f} after {wall:.0f} s")
        if s >= 0.95:
            out["reached_s"] = wall
            out["iterations"] = it
            break
        if wall > cap_s:
            break
    check_finite(ts)
    return out


def update_rate(config, iterations: int = 200) -> float:
    """Iterations per second of ``config``'s chunk once updates run (the buffer
    past its warm-up), compile excluded."""
    cfg = config.replace(warmup_steps=config.batch_size, chunk_iterations=iterations,
                         iterations=iterations)
    tr = make_train(cfg)
    ts = jax.jit(tr.init)(jax.random.key(0))
    chunk = jax.jit(tr.chunk).lower(ts).compile()
    ts = jax.block_until_ready(chunk(ts)[0])  # fills the buffer past the warm-up
    t = time.perf_counter()
    jax.block_until_ready(chunk(ts)[0])
    return iterations / (time.perf_counter() - t)


def bench_widths(widths) -> list[dict]:
    """The recipe's swing-up chunk at other network widths against Table 2's
    (128, 200): iterations (8 updates of batch 256 each) per second."""
    base_cfg = recipes.get().config("swingup")
    base = update_rate(base_cfg)
    print(f"hidden (128, 200): {base:.1f} it/s", flush=True)
    out = []
    for w in widths:
        hidden = tuple(int(v) for v in w.split("x"))
        r = update_rate(base_cfg.replace(hidden=hidden))
        print(f"hidden {hidden}: {r:.1f} it/s ({r / base:.2f}x)", flush=True)
        out.append(entry(f"swing-up iterations/s, hidden {w}", r, "it/s",
                         "hidden 128x200", base))
    return out


def bench_seeds_side_by_side(iterations: int = 200) -> list[dict]:
    """Two seeds of the recipe's swing-up chunk: run one after the other (the
    baseline), vmapped into one program, and side by side in two threads (what
    `jaxpole.rl.driver.run_training` does for several seeds)."""
    from concurrent.futures import ThreadPoolExecutor

    cfg = recipes.get().config("swingup").replace(
        warmup_steps=256, chunk_iterations=iterations, iterations=iterations)
    tr = make_train(cfg)
    chunk = jax.jit(tr.chunk)
    vchunk = jax.jit(jax.vmap(tr.chunk))
    a, b = (jax.block_until_ready(chunk(jax.jit(tr.init)(jax.random.key(k)))[0])
            for k in (0, 1))
    both = driver._packed([a, b])  # stacked along a leading axis, as vmap wants
    jax.block_until_ready(vchunk(both))

    def timed(f):
        t = time.perf_counter()
        jax.block_until_ready(f())
        return time.perf_counter() - t

    one_by_one = timed(lambda: (jax.block_until_ready(chunk(a)), chunk(b)))
    vmapped = timed(lambda: vchunk(both))
    with ThreadPoolExecutor(2) as pool:
        threads = timed(lambda: list(pool.map(
            lambda s: jax.block_until_ready(chunk(s)), (a, b))))
    print(f"two seeds x {iterations} swing-up iterations: one after the other "
          f"{one_by_one:.2f} s, vmapped {vmapped:.2f} s, side by side in two "
          f"threads {threads:.2f} s", flush=True)
    return [entry("two seeds side by side (threads) [s]", threads, "s",
                  "one after the other", one_by_one),
            entry("two seeds vmapped into one program [s]", vmapped, "s",
                  "one after the other", one_by_one)]


def _from_runs(dirs) -> list[float]:
    """The recipe's times to 95 % recorded by `python -m jaxpole.rl.pair_cli ...
    --validate` (``time_to_95_s`` of each ``DIR/policy/evaluation.json``)."""
    import json

    done = []
    for d in dirs:
        with open(os.path.join(d, "policy", "evaluation.json")) as f:
            r = json.load(f)
        if "time_to_95_s" not in r:
            raise SystemExit(f"{d}: evaluation.json has no time_to_95_s (run "
                             "python -m jaxpole.rl.pair_cli with --validate)")
        t = r["time_to_95_s"]
        print(f"recipe seed {r['seed']} ({d}): 95 % after "
              + ("not reached" if t is None else f"{t:.0f} s"), flush=True)
        if t is not None:
            done.append(t)
    print(f"recipe: {len(done)} of {len(dirs)} runs at 95 %; median "
          + (f"{statistics.median(done):.0f} s" if done else "-"), flush=True)
    return done


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--configs", nargs="*", default=["recipe", "paper"],
                    choices=["recipe", "paper"])
    ap.add_argument("--envs", type=int, nargs="*", default=[32, 256, 1024, 4096])
    ap.add_argument("--plants", type=int, default=256)
    ap.add_argument("--recipe", choices=recipes.NAMES, default=recipes.DEFAULT)
    ap.add_argument("--cap-minutes", type=float, default=10.0)
    ap.add_argument("--recipe-runs", nargs="*", default=None, metavar="DIR",
                    help="take the recipe's times to 95 %% from these runs of "
                         "`python -m jaxpole.rl.pair_cli SEED DIR --validate 256` "
                         "(DIR/policy/evaluation.json) instead of training it again")
    ap.add_argument("--widths", nargs="*", default=[], metavar="AxB",
                    help="also time the swing-up chunk at these hidden widths "
                         "(e.g. 64x64 128x128) against Table 2's 128x200")
    ap.add_argument("--seeds-side-by-side", action="store_true",
                    help="also time two seeds one after the other, vmapped, and "
                         "side by side in two threads")
    ap.add_argument("--no-compile", action="store_true")
    ap.add_argument("--json", default=None)
    ap.add_argument("--compile-only", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.compile_only:
        wall, cpu = _compile_once()
        print(f"{wall:.3f} {cpu:.3f}")
        return 0
    print(device_report(), "| load average", os.getloadavg(), flush=True)
    entries = []
    if not a.no_compile:
        c = bench_compile()
        print(f"compile of one training chunk: cold {c['cold_s']:.1f} s "
              f"({c['cold_cpu_s']:.1f} s CPU), warm {c['warm_s']:.1f} s "
              f"({c['warm_cpu_s']:.1f} s CPU)", flush=True)
        entries.append(entry("train compile, warm cache [s]", c["warm_s"], "s",
                             "cold cache", c["cold_s"]))
    enable_compilation_cache()
    if a.widths:
        entries += bench_widths(a.widths)
    if a.seeds_side_by_side:
        entries += bench_seeds_side_by_side()
    recipe = recipes.get(a.recipe).configs()
    paper = {task: paper_config(task, iterations=recipe[task].iterations,
                                chunk_iterations=recipe[task].chunk_iterations)
             for task in recipe}
    results = {}
    if a.recipe_runs:
        results["recipe"] = (_from_runs(a.recipe_runs), len(a.recipe_runs))
    for name in a.configs:
        if name in results:
            continue
        reached = []
        for seed in a.seeds:
            print(f"{name} seed {seed}:", flush=True)
            r = pair_time_to_95(seed, a.plants, a.recipe,
                                None if name == "recipe" else paper)
            reached.append(r["reached_s"])
            print(f"{name} seed {seed}: 95 % after "
                  + ("not reached" if r["reached_s"] is None
                     else f"{r['reached_s']:.0f} s")
                  + f" (the pair: {r['total_s']:.0f} s with compile and validation)",
                  flush=True)
        done = [x for x in reached if x is not None]
        results[name] = (done, len(reached))
        print(f"{name}: {len(done)} of {len(reached)} seeds at 95 %; median "
              + (f"{statistics.median(done):.0f} s" if done else "-"), flush=True)
    for name, (done, runs) in results.items():  # median of the runs that reached it
        entries.append(entry(
            f"time to 95 % (both agents), {name} [s] ({len(done)} of {runs} at 95 %)",
            statistics.median(done) if done else None, "s", None, None))
    base = None
    for n in a.envs:
        cfg = dict(recipe, swingup=recipe["swingup"].replace(
            num_envs=n, buffer_size=max(recipe["swingup"].buffer_size, 4 * n)))
        print(f"num_envs {n}:", flush=True)
        r = swingup_time_to_95(cfg["swingup"], a.seeds[0], a.plants,
                               60 * a.cap_minutes, os.path.join(SHIPPED, "balance"))
        t = r["reached_s"]
        print(f"num_envs {n}: swing-up to 95 % "
              + ("not reached" if t is None else f"{t:.0f} s"), flush=True)
        if n == a.envs[0]:
            base = t
        elif t is not None and base is not None:
            entries.append(entry(f"swing-up time to 95 %, {n} envs [s]", t, "s",
                                 f"{a.envs[0]} envs", base))
    write_json(a.json, entries)
    return 0


if __name__ == "__main__":
    sys.exit(main())
