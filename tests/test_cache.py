"""jaxpole.cache: the persistent compilation cache is the command line's opt-in."""

import jax

from jaxpole import cache


def test_cache_dir_resolution(monkeypatch, tmp_path):
    monkeypatch.setenv("JAXPOLE_CACHE_DIR", str(tmp_path / "c"))
    assert cache.cache_dir() == str(tmp_path / "c")
    for off in ("off", "0", "None", " no "):
        monkeypatch.setenv("JAXPOLE_CACHE_DIR", off)
        assert cache.cache_dir() is None
    monkeypatch.delenv("JAXPOLE_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache.cache_dir() == str(tmp_path / "xdg" / "jaxpole" / "jax")
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache.cache_dir() == str(tmp_path / "home" / ".cache" / "jaxpole" / "jax")


def test_switched_off_in_tests_and_by_the_library():
    # conftest switches it off; nothing in the library switches it on
    import jaxpole.rl.driver  # noqa: F401
    assert cache.enable_compilation_cache() is None
    assert not jax.config.jax_compilation_cache_dir


def test_compile_once_shares_programs_of_equal_text():
    import jax.numpy as jnp

    def make(scale):  # a new closure each time, as each TrainingRun's trainer is
        return lambda x: jnp.sin(x) * scale

    x = jnp.arange(4.0)
    a = cache.compile_once(make(2.0), x)
    b = cache.compile_once(make(2.0), x)
    c = cache.compile_once(make(3.0), x)  # another constant: another program
    d = cache.compile_once(make(2.0), jnp.arange(5.0))  # another shape
    assert a is b and c is not a and d is not a
    assert jnp.array_equal(a(x), jax.jit(make(2.0))(x))
    assert jnp.array_equal(c(x), jnp.sin(x) * 3.0)


def test_compile_once_with_a_key_skips_the_tracing_and_checks_the_arguments():
    import jax.numpy as jnp

    traces = []

    def make(scale):
        def f(x):
            traces.append(1)  # a Python side effect: once per trace
            return jnp.sin(x) * scale
        return f

    x = jnp.arange(4.0)
    a = cache.compile_once(make(2.0), x, key="sin-2")
    b = cache.compile_once(make(2.0), x, key="sin-2")
    assert a is b and len(traces) == 1  # the second was not traced
    # another key, or other argument types under one key: another program
    c = cache.compile_once(make(3.0), x, key="sin-3")
    d = cache.compile_once(make(2.0), jnp.arange(5.0), key="sin-2")
    e = cache.compile_once(make(2.0), x.astype(jnp.int32), key="sin-2")
    assert len({id(a), id(c), id(d), id(e)}) == 4 and len(traces) == 4
    assert jnp.array_equal(c(x), jnp.sin(x) * 3.0)
    assert jnp.array_equal(d(jnp.arange(5.0)), jnp.sin(jnp.arange(5.0)) * 2.0)


def test_training_programs_of_one_static_key_have_equal_text():
    # the key the driver gives compile_once (TrainConfig.static_key): configs that
    # differ only in traced fields must trace the same init and chunk programs
    from jaxpole.rl.agent import hyper_of
    from jaxpole.rl.train import make_train
    from tests._tiny import T

    texts = []
    for cfg in (T, T.replace(gamma=0.5, tau=0.2, actor_lr=1e-2, critic_lr=1e-2,
                             target_noise=0.3, noise_sigma=0.1, actor_cooldown=0.5,
                             iterations=2 * T.iterations)):
        assert cfg.static_key() == T.static_key()
        tr = make_train(cfg)
        k, h = jax.random.key(0), hyper_of(cfg)
        ts = jax.eval_shape(tr.init, k, h, tr.env_params)
        texts.append((jax.jit(tr.init).lower(k, h, tr.env_params).as_text(),
                      jax.jit(tr.chunk).lower(ts).as_text()))
    assert texts[0] == texts[1]
