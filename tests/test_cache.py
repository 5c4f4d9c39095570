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
