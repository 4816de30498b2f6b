"""escort_sim.jit_cache: the package's numba cache files are dropped when any top-level source
changes (numba itself only notices a change of the kernel's own file), kept otherwise."""

from __future__ import annotations

import os

from escort_sim import jit_cache


def _tree(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "__pycache__").mkdir(parents=True)
    (pkg / "physics.py").write_text("x = 1\n")
    (pkg / "social_force.py").write_text("y = 2\n")
    return pkg


def _cache_files(d):
    for name in ("physics.physics_period-93.py311.nbi", "physics.physics_period-93.py311.1.nbc",
                 "social_force.grid_dims-60.py311.nbi", "other.f-1.py311.nbi"):
        (d / name).write_bytes(b"x")


def test_a_source_change_in_another_file_drops_the_cache(tmp_path, monkeypatch):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    pkg = _tree(tmp_path)
    cache = pkg / "__pycache__"
    assert jit_cache.cache_dir(str(pkg)) == str(cache)
    assert jit_cache.purge_if_stale(str(pkg)) is False  # fresh tree: stamped, nothing to drop
    _cache_files(cache)  # what a run compiles
    assert jit_cache.purge_if_stale(str(pkg)) is False  # same sources: kept
    assert len(list(cache.glob("*.nb?"))) == 4
    (pkg / "social_force.py").write_text("y = 3\n")  # an edit of a file the kernels call
    assert jit_cache.purge_if_stale(str(pkg)) is True
    assert sorted(p.name for p in cache.glob("*.nb?")) == ["other.f-1.py311.nbi"]  # not ours: kept
    assert jit_cache.purge_if_stale(str(pkg)) is False  # stamped again


def test_unstamped_cache_files_are_dropped_and_numba_cache_dir_is_followed(tmp_path, monkeypatch):
    from numba.core.caching import _CacheLocator

    pkg = _tree(tmp_path)
    user = tmp_path / "numba_cache"
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(user))
    d = jit_cache.cache_dir(str(pkg))
    # the same folder numba's UserProvidedCacheLocator uses for a file of the package
    assert d == os.path.join(str(user), _CacheLocator.get_suitable_cache_subpath(str(pkg / "physics.py")))
    os.makedirs(d)
    _cache_files(type(pkg)(d))
    assert jit_cache.purge_if_stale(str(pkg)) is True  # files of unknown provenance (no stamp)
    assert jit_cache.purge_if_stale(str(pkg)) is False


def test_the_package_is_stamped_on_import():
    import escort_sim  # noqa: F401

    stamp = os.path.join(jit_cache.cache_dir(), jit_cache.STAMP)
    if os.access(os.path.dirname(jit_cache.PACKAGE_DIR), os.W_OK):
        with open(stamp) as fh:
            assert fh.read().strip() == jit_cache.sources_hash()
