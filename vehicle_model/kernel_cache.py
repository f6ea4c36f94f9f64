"""Keep numba's on-disk cache of the compiled kernels honest.

numba keys a cached function on its own source file only, but the RK4 kernel in dynamics.py compiles
in the force and joint functions of forces.py and joints.py: edit one of those and numba would go on
loading the old machine code. Before the kernels are imported we hash their sources (rotors.py too:
the frame step compiles the rotor model in) and drop the cache when the hash changed.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent
_KERNEL_SOURCES = ("dynamics.py", "forces.py", "joints.py", "rotors.py")


def sources_digest() -> str:
    digest = hashlib.sha256()
    for name in _KERNEL_SOURCES:
        digest.update((_PACKAGE / name).read_bytes())
    return digest.hexdigest()


def invalidate_stale_cache() -> bool:
    """Delete cached kernels compiled from other sources than the current ones; True if any were."""
    cache_dir = _PACKAGE / "__pycache__"
    stamp = cache_dir / "kernels.sha256"
    current = sources_digest()
    try:
        if stamp.read_text() == current:
            return False
    except OSError:
        pass
    removed = False
    for name in _KERNEL_SOURCES:
        stem = name.removesuffix(".py")
        for path in cache_dir.glob(f"{stem}.*.nb[ic]"):
            path.unlink(missing_ok=True)
            removed = True
    try:
        cache_dir.mkdir(exist_ok=True)
        stamp.write_text(current)
    except OSError:  # a read-only install: numba then recompiles in memory, which is still correct
        pass
    return removed
