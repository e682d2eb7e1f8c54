"""The on-disk cache of compiled kernels, keyed on every source file a kernel can compile.

numba's own cache (``njit(cache=True)``) stamps an entry with the kernel's own file only, but
a kernel inlines ``jitable`` helpers from other files (the fusion kernel in fusion/step.py
calls integrate.exp_step): edit integrate.py and the fusion kernel kept returning the old
code's numbers. Its entries also sat in ``__pycache__`` beside the sources and named the
modules they were compiled from, so a cache written while the package had other module names
failed to load (ModuleNotFoundError for the old name).

Here every kernel is stamped with one SHA-256 (``source_stamp``) over

* every ``.py`` file under ``orientation/``, by relative path and content: kernels compile
  code from orientation/ only (it imports nothing else of imutrack), and _jit.py's compile
  flags are in it;
* the package's module name (``imutrack.orientation``): compiled entries refer to modules by name;
* the versions of Python, numba, llvmlite and numpy.

An entry whose stamp differs from the running code's is never loaded (numba recompiles and
overwrites it). Entries live in a user cache directory, so a read-only site-packages works:
``$IMUTRACK_CACHE_DIR``, else ``$XDG_CACHE_HOME/imutrack``, else ``~/.cache/imutrack``; below
it ``numba/<kernel module>-<hash of the kernel's file path and module name>``, so two copies of
the package (other folders or other module names) never share an entry.

This plugs into numba's private caching classes (numba.core.caching: ``_CacheLocator``,
``FunctionCache``, ``CompileResultCacheImpl``; the dispatcher's ``_cache``). Where they are
absent or not as expected, where ``NUMBA_CACHE_LOCATOR_CLASSES`` overrides the locators, or
where the cache directory cannot be written, kernels get no on-disk cache: each process
compiles them once, and nothing can be stale.
"""

from __future__ import annotations

import functools
import hashlib
import os
import sys
from pathlib import Path

#: The folder whose sources every kernel's stamp covers (orientation/).
SOURCE_ROOT = Path(__file__).resolve().parent
#: The module name of that folder (``imutrack.orientation``).
PACKAGE = __name__.rpartition(".")[0]


def cache_root() -> Path:
    """The user cache directory of imutrack (``$IMUTRACK_CACHE_DIR``, else the XDG cache)."""
    explicit = os.environ.get("IMUTRACK_CACHE_DIR", "")
    if explicit:
        return Path(explicit)
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    base = Path(xdg) if os.path.isabs(xdg) else Path.home() / ".cache"
    return base / "imutrack"


@functools.cache
def source_stamp() -> str:
    """SHA-256 (hex) of orientation/'s sources, the package's module name and the compiler's versions.

    Computed once per process, when the first kernel is defined (at import).
    """
    import llvmlite
    import numba
    import numpy

    digest = hashlib.sha256()

    def add(data: bytes) -> None:
        digest.update(len(data).to_bytes(8, "little"))
        digest.update(data)

    for text in (PACKAGE, sys.version, numba.__version__, llvmlite.__version__, numpy.__version__):
        add(text.encode())
    for path in sorted(SOURCE_ROOT.rglob("*.py")):
        add(path.relative_to(SOURCE_ROOT).as_posix().encode())
        add(path.read_bytes())
    return digest.hexdigest()


def kernel_cache_path(py_func, py_file: str) -> Path:
    """The folder of ``py_func``'s entries: one per kernel module, file path and module name."""
    path = Path(py_file).resolve()
    path.relative_to(SOURCE_ROOT)  # ValueError for a kernel outside what the stamp covers
    module = py_func.__module__
    key = hashlib.sha256(f"{path}\0{module}".encode()).hexdigest()[:16]
    return cache_root() / "numba" / f"{module}-{key}"


@functools.cache
def _cache_class():
    """numba's FunctionCache with the locator above, or None when numba's caching API is not as expected."""
    try:
        from numba.core import caching
    except ImportError:
        return None
    needed = ("_CacheLocator", "CompileResultCacheImpl", "FunctionCache", "NullCache")
    if not all(isinstance(getattr(caching, name, None), type) for name in needed):
        return None

    class Locator(caching._CacheLocator):
        """Entries in the user cache directory, stamped with ``source_stamp()``."""

        def __init__(self, py_func, py_file):
            self._py_file = py_file  # numba names it in warnings
            self._lineno = py_func.__code__.co_firstlineno
            self._cache_path = str(kernel_cache_path(py_func, py_file))

        def get_cache_path(self):
            return self._cache_path

        def get_source_stamp(self):
            return source_stamp()

        def get_disambiguator(self):
            return str(self._lineno)

        @classmethod
        def from_function(cls, py_func, py_file):
            locator = cls(py_func, py_file)
            locator.ensure_cache_path()  # OSError where it cannot be written
            return locator

    class CacheImpl(caching.CompileResultCacheImpl):
        _locator_classes = [Locator]

    class KernelCache(caching.FunctionCache):
        _impl_class = CacheImpl

    return KernelCache


def attach(dispatcher) -> bool:
    """Give ``dispatcher`` (numba.njit without cache) the on-disk cache; False (no disk cache) where it cannot."""
    cache_class = _cache_class()
    if cache_class is None:
        return False
    from numba.core import caching, config

    if getattr(config, "CACHE_LOCATOR_CLASSES", None):
        return False  # numba would use those locators instead of ours
    if not isinstance(getattr(dispatcher, "_cache", None), caching.NullCache):
        return False
    try:
        cache = cache_class(dispatcher.py_func)
    except Exception:  # any failure inside numba's private API means: no disk cache
        return False
    dispatcher._cache = cache
    return True
