"""numba's on-disk caches of icenav's compiled kernels, kept in step with the source.

numba keys a cached kernel on the modification time and size of the file that defines it, not
on those of the functions it inlines from other files. After an update that changes
``ocean/flow.py`` alone (a ``git pull`` into an editable install), ``simulation/kernel.py``'s
cached step would still run the old flow code. So on import the package's sources are
fingerprinted (each file's path, size and modification time, no reading), and where the
fingerprint differs from the one the caches were built with, every cached kernel of the package
is removed; numba compiles them again on first use. A read-only installation (whose files an
upgrade replaces all together) is left as it is.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

#: The fingerprint the package's caches were built with, in its top ``__pycache__``.
MARKER = "numba-sources.sha256"
#: numba's cache files: an index and its compiled overloads, beside each module's bytecode.
CACHE_PATTERNS = ("*.nbi", "*.nbc")


def sources_fingerprint(package: Path) -> str:
    """SHA-256 of the path, size and modification time (ns) of every ``.py`` file under
    ``package``."""
    digest = hashlib.sha256()
    for path in sorted(package.rglob("*.py")):
        stat = path.stat()
        digest.update(f"{path.relative_to(package)}\0{stat.st_size}\0{stat.st_mtime_ns}\n"
                      .encode())
    return digest.hexdigest()


def refresh(package: Path) -> bool:
    """Remove the package's cached kernels if its sources changed since they were built (or
    nothing records what they were built from); True if it did. OSErrors (a read-only
    installation, a file another process removed first) leave things as they are."""
    marker = package / "__pycache__" / MARKER
    try:
        fingerprint = sources_fingerprint(package)
        if marker.is_file() and marker.read_text() == fingerprint:
            return False
        for pattern in CACHE_PATTERNS:
            for cached in package.rglob(f"__pycache__/{pattern}"):
                cached.unlink(missing_ok=True)
        marker.parent.mkdir(exist_ok=True)
        partial = marker.with_name(f"{MARKER}.{os.getpid()}.tmp")
        partial.write_text(fingerprint)
        partial.replace(marker)
    except OSError:
        return False
    return True
