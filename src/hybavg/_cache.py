"""hybavg's on-disk compile cache: a private per-user directory, Numba's caches inside it, checked.

Location: ``$HYBAVG_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/hybavg``, else ``~/.cache/hybavg``.
The directory is used only when it is *safe*: a real directory (not a symbolic link) owned by the
current user and writable by nobody else (as ssh and pip require of their private files); hybavg
creates it with mode 0700. When no safe directory exists, compiled code is kept in a fresh private
temporary directory for this process only (a warning says so once), so nothing is ever loaded from
a place another user could have written.

Inside it:

- ``models/``: the generated source of each model's functions (``hybavg_model_<hash>.py``, the
  file name is the SHA-256 of the text) and Numba's cache of their machine code, and the
  descriptions of built model files (``description-<key>.json``, :mod:`hybavg._described`);
- ``engine-<hash>/``: Numba's cache of the engine (:mod:`hybavg._engine`), the hash covering the
  text of every engine module, the Numba version and the Python version, so that any change of
  the engine, in any of its files, compiles it anew.

Numba's cache files there are written atomically (a unique temporary name, then a rename) and
carry a SHA-256 of their content; an entry that is truncated, garbled or unreadable is discarded
and rebuilt (with one warning line), never crashed on.
"""

from __future__ import annotations

import atexit
import contextlib
import hashlib
import logging
import os
import shutil
import stat
import sys
import tempfile
import threading
from importlib import resources
from pathlib import Path
from typing import Any

logger = logging.getLogger("hybavg")

_lock = threading.RLock()
_root: Path | None = None
_root_env: tuple[str | None, str | None, str | None] | None = None
_warned: set[str] = set()

ENGINE_MODULES = ("contract.py", "calls.py", "kernels.py", "rmap.py", "tableaus.py")
#: How the engine is compiled beyond Numba's defaults (part of the engine hash, so that a cache holds
#: the code of one setting): LLVM's loop vectoriser is off for the engine's modules. Its loops run
#: over a model's few states (N + N nc components), too few for the vectorised loop to run, so its
#: run-time checks only cost time: measured, the return-map paths run 7-15% faster without it, the
#: stance loop the same, and the compile is no slower (benchmarks/RESULTS.md). LLVM's IR passes run
#: at level 2 rather than Numba's 3 (machine code is still generated at Numba's level): the engine's
#: code runs as fast (stance loop, fixed point and batch within noise) and the one-time compile
#: takes about 10% less CPU (the IR of a callee is optimised again in each caller's module).
ENGINE_CODEGEN = "loop-vectorize=0 opt=2"
_ENGINE_OPT = 2
_ENGINE_SYMBOL = "6hybavg7_engine"  # in the mangled name of every function of hybavg._engine
_MAGIC = b"HYBAVG-NBC1\n"


def warn_once(key: str, message: str) -> None:
    """Log ``message`` as a warning the first time ``key`` is seen in this process."""
    if key not in _warned:
        _warned.add(key)
        logger.warning(message)


def _is_safe_dir(path: Path) -> str | None:
    """None when ``path`` is a directory we may load code from, else the reason it is not."""
    try:
        st = os.lstat(path)
    except OSError as exc:
        return f"cannot stat it ({exc.strerror})"
    if stat.S_ISLNK(st.st_mode):
        return "it is a symbolic link"
    if not stat.S_ISDIR(st.st_mode):
        return "it is not a directory"
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        return f"it is owned by uid {st.st_uid}, not by this user (uid {os.getuid()})"
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return f"it is writable by other users (mode {stat.S_IMODE(st.st_mode):o})"
    if not os.access(path, os.W_OK | os.X_OK):
        return "it is not writable"
    return None


def _make_private(path: Path) -> str | None:
    """Create ``path`` (and missing parents) with mode 0700 when absent; None when it is then safe."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with contextlib.suppress(FileExistsError):
            os.mkdir(path, 0o700)
    except OSError as exc:
        return f"cannot create it ({exc.strerror})"
    return _is_safe_dir(path)


def _configured() -> Path | None:
    env = os.environ.get("HYBAVG_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    if xdg:
        return Path(xdg) / "hybavg"
    try:
        home = Path.home()
    except (RuntimeError, KeyError):  # no HOME and no passwd entry
        return None
    return home / ".cache" / "hybavg"


def cache_root() -> Path:
    """The safe cache directory of this process (see the module docstring)."""
    global _root, _root_env
    env = (os.environ.get("HYBAVG_CACHE_DIR"), os.environ.get("XDG_CACHE_HOME"), os.environ.get("HOME"))
    with _lock:
        if _root is not None and _root_env == env:
            return _root
        wanted = _configured()
        reason = "no cache directory is configured and there is no home directory"
        if wanted is not None:
            reason_or_none = _make_private(wanted)
            if reason_or_none is None:
                _root, _root_env = wanted.resolve(), env
                return _root
            reason = f"{wanted} is not a safe cache directory: {reason_or_none}"
        tmp = Path(tempfile.mkdtemp(prefix="hybavg-cache-"))  # private (0700) and unique
        atexit.register(shutil.rmtree, tmp, ignore_errors=True)  # for this process only: gone at its exit
        warn_once("cache:" + str(wanted),
                  f"hybavg: {reason}; compiled code is kept for this process only (in {tmp}). "
                  "Set HYBAVG_CACHE_DIR to a directory of your own to keep it.")
        _root, _root_env = tmp, env
        return _root


def is_persistent() -> bool:
    """Whether this process's cache directory is the configured one, kept across processes (not a
    private temporary one, see :func:`cache_root`)."""
    wanted = _configured()
    return wanted is not None and cache_root() == wanted.resolve()


def models_dir() -> Path:
    """Directory of the generated model modules and their Numba caches."""
    d = cache_root() / "models"
    reason = _make_private(d)
    if reason is not None:
        raise OSError(f"model cache directory {d}: {reason}")
    return d


@__import__("functools").lru_cache(maxsize=1)
def engine_hash() -> str:
    """Hash of the engine's source text, how it is compiled, the Numba version and the Python version."""
    import numba
    from numba.core import config

    h = hashlib.sha256()
    pkg = resources.files("hybavg") / "_engine"
    for name in ENGINE_MODULES:
        h.update(name.encode())
        h.update(pkg.joinpath(name).read_bytes())
    h.update(ENGINE_CODEGEN.encode())
    # the level in effect (NUMBA_OPT may be lower)
    h.update(str(min(int(getattr(config, "OPT")), _ENGINE_OPT)).encode())  # noqa: B009
    h.update(numba.__version__.encode())
    h.update(sys.version.encode())
    return h.hexdigest()[:20]


def engine_dir() -> Path:
    """Directory of Numba's cache of the engine for this engine text."""
    d = cache_root() / f"engine-{engine_hash()}"
    reason = _make_private(d)
    if reason is not None:
        raise OSError(f"engine cache directory {d}: {reason}")
    return d


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a unique temporary file in the same directory."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


# ------------------------------------------------------------------ Numba integration
_ENGINE_DIR_NAME = str(Path(__file__).resolve().parent / "_engine")


def _ours(obj) -> bool:
    """Whether a Numba cache object lives in hybavg's cache directory."""
    try:
        return str(obj._cache_path).startswith(str(cache_root()))
    except Exception:  # noqa: BLE001
        return False


def _install_locator(caching: Any) -> None:
    """hybavg's cache locator, first in Numba's list: engine and generated model modules only."""
    class _HybavgLocator(caching._SourceFileBackedLocatorMixin, caching._CacheLocator):
        """Engine modules: cached in engine-<hash>/, stamped with the engine hash. Generated model
        modules (in models/): cached beside them, stamped with their content hash."""

        def __init__(self, py_func, py_file, engine: bool):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            self._engine = engine
            self._path = str(engine_dir() if engine else models_dir())

        def get_cache_path(self):
            return self._path

        def get_source_stamp(self):
            if self._engine:
                return engine_hash()
            return super().get_source_stamp()

        @classmethod
        def from_function(cls, py_func, py_file):
            f = str(Path(py_file).resolve())
            if os.path.dirname(f) == _ENGINE_DIR_NAME:
                engine = True
            elif os.path.basename(f).startswith("hybavg_model_") and os.path.dirname(f) == str(models_dir()):
                engine = False
            else:
                return None
            self = cls(py_func, py_file, engine)
            self.ensure_cache_path()
            return self

    impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl")  # noqa: B009 (renamed in 0.61)
    impl._locator_classes.insert(0, _HybavgLocator)


def _install_checked_files(caching: Any) -> None:
    """Self-checking cache files (atomic writes, a SHA-256 per entry, damaged entries discarded)."""
    orig_load_index = caching.IndexDataCacheFile._load_index
    orig_load_data = caching.IndexDataCacheFile._load_data
    orig_save_data = caching.IndexDataCacheFile._save_data

    def _load_index(self):
        if not _ours(self):
            return orig_load_index(self)
        try:
            return orig_load_index(self)
        except Exception as exc:  # noqa: BLE001 - garbled index: start afresh
            warn_once("index:" + self._index_path,
                      f"hybavg: discarding a damaged compile-cache index {self._index_path} "
                      f"({type(exc).__name__}); it is rebuilt")
            return {}

    def _load_data(self, name):
        if not _ours(self):
            return orig_load_data(self, name)
        path = self._data_path(name)
        with open(path, "rb") as f:
            blob = f.read()
        n = len(_MAGIC)
        ok = (blob.startswith(_MAGIC) and len(blob) >= n + 32
              and hashlib.sha256(blob[n + 32:]).digest() == blob[n:n + 32])
        if ok:
            try:
                return caching.pickle.loads(blob[n + 32:])
            except Exception:  # noqa: BLE001
                ok = False
        warn_once("data:" + path, f"hybavg: discarding a damaged compile-cache entry {path}; it is rebuilt")
        raise OSError(f"damaged cache entry {path}")  # IndexDataCacheFile.load: a miss

    def _save_data(self, name, data):
        if not _ours(self):
            return orig_save_data(self, name, data)
        payload = self._dump(data)
        blob = _MAGIC + hashlib.sha256(payload).digest() + payload
        path = Path(self._data_path(name))
        atomic_write(path, blob)

    cls = caching.IndexDataCacheFile
    setattr(cls, "_load_index", _load_index)  # noqa: B010
    setattr(cls, "_load_data", _load_data)  # noqa: B010
    setattr(cls, "_save_data", _save_data)  # noqa: B010


def _install_lean_load(caching: Any) -> None:
    """Loads from hybavg's cache without refreshing Numba's compiler (see below)."""
    orig_load_overload = caching.Cache.load_overload

    def load_overload(self, sig, target_context):
        if not _ours(self):
            return orig_load_overload(self, sig, target_context)
        # Numba refreshes its whole compiler before it looks into a cache (it imports every
        # lowering module, SciPy's BLAS among them, and installs their registries: most of a warm
        # process's start-up). Machine code loaded from the cache needs only the runtime (NRT);
        # on a miss Numba compiles, and its compiler refreshes itself first.
        from numba.core.runtime import rtsys

        rtsys.initialize(target_context)
        with self._guard_against_spurious_io_errors():
            return self._load_overload(sig, target_context)

    setattr(caching.Cache, "load_overload", load_overload)  # noqa: B010


def _install_engine_codegen() -> None:
    """Compile LLVM modules that hold engine code with the options of ``ENGINE_CODEGEN``."""
    from numba.core import codegen, config

    lib = codegen.CPUCodeLibrary
    orig_functions = lib._optimize_functions
    orig_final = lib._optimize_final_module

    @contextlib.contextmanager
    def engine_options(module: Any) -> Any:
        if not any(_ENGINE_SYMBOL in f.name for f in module.functions if not f.is_declaration):
            yield
            return
        saved = getattr(config, "LOOP_VECTORIZE"), getattr(config, "OPT")  # noqa: B009
        # both are read when a pass manager is built (under Numba's compiler lock); a lower NUMBA_OPT
        # set by the user (e.g. 0 for debugging) is kept
        setattr(config, "LOOP_VECTORIZE", 0)  # noqa: B010
        if int(saved[1]) > _ENGINE_OPT:
            setattr(config, "OPT", type(saved[1])(_ENGINE_OPT))  # noqa: B010
        try:
            yield
        finally:
            setattr(config, "LOOP_VECTORIZE", saved[0])  # noqa: B010
            setattr(config, "OPT", saved[1])  # noqa: B010

    def _optimize_functions(self, ll_module):
        with engine_options(ll_module):
            return orig_functions(self, ll_module)

    def _optimize_final_module(self):
        with engine_options(self._final_module):
            return orig_final(self)

    setattr(lib, "_optimize_functions", _optimize_functions)  # noqa: B010
    setattr(lib, "_optimize_final_module", _optimize_final_module)  # noqa: B010


def install_numba_hooks() -> None:
    """Point Numba's cache of hybavg's own functions into the safe directory, make its cache
    files self-checking and its loads lean, and compile the engine with ``ENGINE_CODEGEN``. Other
    users of Numba in the process are not affected."""
    from numba.core import caching

    if getattr(caching, "_hybavg_hooks", False):
        return
    _install_locator(caching)
    _install_checked_files(caching)
    _install_lean_load(caching)
    _install_engine_codegen()
    setattr(caching, "_hybavg_hooks", True)  # noqa: B010
