"""numba's cached kernels are removed when any of the package's sources changes
(``icenav._kernel_cache``): numba itself checks only the defining file, not the files whose
functions it inlined."""

from __future__ import annotations

import os

from icenav import _kernel_cache


def make_package(root):
    package = root / "pkg"
    (package / "sub" / "__pycache__").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "sub" / "flow.py").write_text("x = 1\n")
    (package / "sub" / "kernel.py").write_text("from pkg.sub.flow import x\n")
    return package


def cache_of(package):
    cached = package / "sub" / "__pycache__" / "kernel.step-10.py311.nbi"
    cached.write_bytes(b"index")
    (package / "sub" / "__pycache__" / "kernel.step-10.py311.1.nbc").write_bytes(b"code")
    return cached


def test_a_change_in_another_file_removes_the_cached_kernels(tmp_path):
    package = make_package(tmp_path)
    cached = cache_of(package)
    assert _kernel_cache.refresh(package)  # built from unknown sources: removed
    assert not cached.exists() and not list(package.rglob("*.nbc"))
    cached = cache_of(package)
    assert not _kernel_cache.refresh(package) and cached.exists()  # same sources: kept
    flow = package / "sub" / "flow.py"
    flow.write_text("x = 2\n")  # the inlined file changes, kernel.py does not
    stat = flow.stat()
    os.utime(flow, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000))
    assert _kernel_cache.refresh(package)
    assert not cached.exists()
    assert (package / "__pycache__" / _kernel_cache.MARKER).read_text() == (
        _kernel_cache.sources_fingerprint(package))
    assert not list(package.rglob("*.tmp"))


def test_a_read_only_installation_is_left_as_it_is(tmp_path, monkeypatch):
    package = make_package(tmp_path)
    cached = cache_of(package)

    def refused(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(type(cached), "unlink", refused)
    monkeypatch.setattr(type(cached), "write_text", refused)
    assert not _kernel_cache.refresh(package)
    assert cached.exists() and not (package / "__pycache__" / _kernel_cache.MARKER).exists()
