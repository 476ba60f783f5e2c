"""The on-disk gains cache: a hit returns the stored certified gains; any content input changes
the key; a damaged entry is synthesised again."""
import jax
import numpy as np

from eabs_jax.params import make_params
from studies.gains_cache import cache_key, cached_design


def _same(a, b):
    return all(np.array_equal(np.asarray(x), np.asarray(y))
               for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))


def test_cache_hit_miss_and_damaged_entry(tmp_path, monkeypatch):
    monkeypatch.setenv("EABS_CACHE_DIR", str(tmp_path))
    params = make_params()
    first, _meta, source = cached_design(params, "paper", "theorem2", polytope=None)
    assert source.startswith(str(tmp_path)) and len(list(tmp_path.glob("*.npz"))) == 1
    again, meta, source_again = cached_design(params, "paper", "theorem2", polytope=None)
    assert source_again == source and _same(first, again) and meta["design"] == "theorem2"
    keys = {cache_key(params, "paper", "theorem2", "paper"),
            cache_key(make_params(m=5500.0), "paper", "theorem2", "paper"),
            cache_key(make_params("wet"), "paper", "theorem2", "paper"),
            cache_key(params, "slip", "theorem2", "paper"),
            cache_key(params, "paper", "theorem3", "paper"),
            cache_key(params, "paper", "theorem2", "integral"),
            cache_key(params, "paper", "theorem2", "paper", eps=1.0)}
    assert len(keys) == 7
    (tmp_path / f"{cache_key(params, 'paper', 'theorem2', 'paper')}.npz").write_bytes(b"junk")
    redone, _meta, source_redone = cached_design(params, "paper", "theorem2", polytope=None)
    assert source_redone == source and _same(first, redone)


def test_cache_off(tmp_path, monkeypatch):
    monkeypatch.setenv("EABS_CACHE_DIR", "off")
    from studies.gains_cache import cache_dir

    assert cache_dir() is None


def test_compilation_cache_folder_follows_the_environment(tmp_path, monkeypatch):
    from studies.compilation_cache import compilation_cache_dir

    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.delenv("EABS_XLA_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert compilation_cache_dir() == tmp_path / "eabs-jax" / "xla"
    monkeypatch.setenv("EABS_XLA_CACHE_DIR", str(tmp_path / "mine"))
    assert compilation_cache_dir() == tmp_path / "mine"
    monkeypatch.setenv("EABS_XLA_CACHE_DIR", "off")
    assert compilation_cache_dir() is None
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "jax"))
    assert compilation_cache_dir() == tmp_path / "jax"
