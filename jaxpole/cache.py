"""Compiled programs kept for reuse: in the process (always), on disk (an opt-in).

`compile_once(fn, *args)` lowers ``jax.jit(fn)`` for ``args`` and compiles it, unless
a program of the same lowered text was compiled before in this process: equal text,
equal program, so two runs of one shape (two `jaxpole.rl.driver.TrainingRun`s of one
config, a run and its resume) compile once. A caller that knows what shapes the
program (``key=``, e.g. a config's static fields) skips the tracing and lowering too
when a program of that key and those argument types is kept. Nothing is written
anywhere.

JAX's persistent compilation cache: the command line's opt-in, never the library's.

`enable_compilation_cache` points JAX at a directory where compiled programs are kept
across processes, so a second run of the same shapes loads its programs instead of
compiling them. The ``jaxpole`` command line and ``python -m jaxpole.rl.pair_cli``
switch it on at start; library calls (and so the tests) never write it unless their
caller does.

Where it lives: ``$JAXPOLE_CACHE_DIR``, else ``$XDG_CACHE_HOME/jaxpole/jax``, else
``~/.cache/jaxpole/jax``. ``JAXPOLE_CACHE_DIR=off`` (or ``0``, ``none``) switches it
off.
"""

from __future__ import annotations

import collections
import hashlib
import os
import threading

import jax

OFF = ("off", "0", "none", "false", "no")
MIN_COMPILE_SECONDS = 0.5  # programs compiled faster than this are not stored
PROGRAMS_KEPT = 16  # compiled programs `compile_once` keeps (least recently used out)

_programs: collections.OrderedDict = collections.OrderedDict()
_programs_lock = threading.Lock()


def _kept(key):
    with _programs_lock:
        if key in _programs:
            _programs.move_to_end(key)
            return _programs[key]
    return None


def compile_once(fn, *args, key=None):
    """``jax.jit(fn).lower(*args).compile()``, reusing a program of the same lowered
    text compiled earlier in this process (module docstring). Returns the compiled
    program (call it with arguments of ``args``' shapes and dtypes).

    ``key`` (hashable, optional): the caller's name for everything besides the
    arguments' types that shapes ``fn``'s program (for a training run: its
    config's `static_key` and its balancer's architecture). A program kept under
    an equal key, equal argument types (tree structure, shapes, dtypes) and the
    same ``jax_enable_x64`` is returned without tracing ``fn``; the caller vouches
    that equal keys trace equal programs."""
    if key is not None:
        leaves, tree = jax.tree_util.tree_flatten(args)
        key = ("key", key, str(tree), tuple(str(jax.typeof(v)) for v in leaves),
               bool(jax.config.jax_enable_x64))
        kept = _kept(key)
        if kept is not None:
            return kept
    lowered = jax.jit(fn).lower(*args)
    if key is None:
        key = hashlib.sha256(lowered.as_text().encode()).hexdigest()
        kept = _kept(key)
        if kept is not None:
            return kept
    compiled = lowered.compile()
    with _programs_lock:
        _programs[key] = compiled
        while len(_programs) > PROGRAMS_KEPT:
            _programs.popitem(last=False)
    return compiled


def cache_dir() -> str | None:
    """The cache directory (module docstring), or None when switched off."""
    env = os.environ.get("JAXPOLE_CACHE_DIR")
    if env is not None and env.strip().lower() in OFF:
        return None
    if env:
        return env
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(
        os.path.expanduser("~"), ".cache")
    return os.path.join(base, "jaxpole", "jax")


def enable_compilation_cache() -> str | None:
    """Switch on JAX's persistent compilation cache at `cache_dir` (unless the user
    set one through JAX's own config, which is kept); returns its directory, or None
    when switched off or when it cannot be created."""
    if jax.config.jax_compilation_cache_dir:
        return jax.config.jax_compilation_cache_dir
    path = cache_dir()
    if path is None:
        return None
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    return path
