"""Optional numba compilation for batch kernels.

``njit`` compiles a kernel with numba when it can be imported and returns None
otherwise, so every caller keeps a pure-numpy path. ``jitable`` marks a scalar helper
that plain Python calls as it is and compiled kernels inline (numba's register_jitable).
Set ``IMUTRACK_NO_NUMBA=1`` to force the numpy paths (tests use it to check that both
give the same answer). Compiled kernels are kept on disk by ``_kernel_cache``, keyed on
every source file they can compile (never numba's own cache=True, which is keyed on the
kernel's own file only).
"""

from __future__ import annotations

import os
from types import ModuleType

from . import _kernel_cache

_numba: ModuleType | None
try:  # numba is a dependency, but a platform it does not support must still work.
    import numba as _numba
except ImportError:  # pragma: no cover - exercised only where numba is absent
    _numba = None

ENABLED = _numba is not None and os.environ.get("IMUTRACK_NO_NUMBA", "") in ("", "0")


def njit(function):
    """numba.njit(nogil=True, error_model="numpy") of ``function`` with the on-disk kernel
    cache (when numba's caching API allows it), or None without numba."""
    if _numba is None or not ENABLED:
        return None
    dispatcher = _numba.njit(nogil=True, error_model="numpy")(function)
    _kernel_cache.attach(dispatcher)
    return dispatcher


def jitable(function):
    """``function`` itself, made callable from compiled kernels when numba is enabled."""
    if not ENABLED:
        return function
    from numba.extending import register_jitable

    return register_jitable(function)
