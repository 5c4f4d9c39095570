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
