"""JAX's persistent compilation cache for the command line.

A command in a new process traces its functions again, but with the cache on, XLA's compiled
executables are read from disk instead of compiled. The cache lives in the user's cache folder
(``$XDG_CACHE_HOME/jaxvisco`` or ``~/.cache/jaxvisco``), one subfolder per jax version; the
``--no-compile-cache`` flag or ``JAXVISCO_COMPILE_CACHE=0`` turns it off, ``--cache-dir`` moves
it (and turns it on whatever the environment says). JAX reads these settings once, at its
first compilation, so they are applied before the command computes anything.
"""

import contextlib
import functools
import hashlib
import importlib.util
import os
import tempfile
from pathlib import Path


def default_cache_dir() -> Path:
    import jax

    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "jaxvisco" / f"jax-{jax.__version__}"


def enable(path) -> str | None:
    """Compile into and from ``path``; returns the folder, or None if it cannot be written."""
    import jax

    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    if not os.access(path, os.W_OK):
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    # every compiled function counts: the fits are many small executables
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return str(path)


def enable_compilation_cache(path=None) -> str | None:
    """Keep XLA's compiled programs on disk so that a new Python process (a notebook
    restarted, a script run again) loads instead of compiling them: the command line's
    cache (``~/.cache/jaxvisco``, one folder per jax version) or ``path``. Call it before
    anything compiles; returns the folder, or None if it cannot be written. Tracing the
    Python is not spared, compiling is."""
    return enable(default_cache_dir() if path is None else path)


def enable_for_cli(args) -> str | None:
    """The cache as the flags ``--no-compile-cache`` / ``--cache-dir`` ask."""
    if getattr(args, "no_compile_cache", False):
        return None
    if getattr(args, "cache_dir", None):
        folder = enable(args.cache_dir)
    elif os.environ.get("JAXVISCO_COMPILE_CACHE", "1").strip().lower() in ("0", "off", "no"):
        return None
    else:
        folder = enable(default_cache_dir())
    return folder


@contextlib.contextmanager
def cacheable(folder):
    """Inside: traced programs are stored in and reused from ``folder/exports`` (see
    :func:`call`), and equinox's runtime checks are traced in their ``nan`` form
    (``EQX_ON_ERROR=nan``): a failed check makes the result NaN instead of raising through a
    host callback, and code with a host callback can neither be exported nor written to the
    persistent cache. The command line checks its inputs before it computes, and the fits
    treat a NaN prediction as missing, so nothing is lost. Outside, nothing changes."""
    global _exports
    try:
        import equinox._errors as errors
    except ImportError:  # another equinox layout: the checks stay, the cache misses
        errors = None
    before = getattr(errors, "EQX_ON_ERROR", None)
    before_exports = _exports
    if before == "raise":
        errors.EQX_ON_ERROR = "nan"
        if importlib.util.find_spec("flatbuffers") is not None:  # jax.export serializes
            _exports = Path(folder) / "exports"
    try:
        yield
    finally:
        _exports = before_exports
        if before is not None:
            errors.EQX_ON_ERROR = before


# The folder of serialized exports while the command line has the cache on (else None).
_exports: Path | None = None


@functools.cache
def _source_digest(root: Path | None = None) -> str:
    """A digest of jaxvisco's own source (of the package at ``root``, default this one),
    every module of every subpackage: an export from other code is never reused (read once
    per process)."""
    h = hashlib.sha256()
    root = Path(__file__).parent if root is None else Path(root)
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def call(fn, *args):
    """``fn(*args)``; with exports enabled, through a serialized ``jax.export`` of ``fn``.

    The persistent cache spares XLA's compilation but not the tracing of Python, which is
    most of what remains of a second command-line fit. So the traced program itself is
    stored, keyed by the function, its arguments' structure, shapes and static values, the
    jax version and a digest of jaxvisco's source, and the next process calls it without
    tracing. Anything that cannot be exported or read back falls back to ``fn(*args)``."""
    if _exports is None:
        return fn(*args)
    import equinox as eqx
    import jax

    raw = getattr(fn, "__wrapped__", fn)
    dyn, static = eqx.partition(args, eqx.is_array)
    leaves, treedef = jax.tree.flatten(dyn)
    try:
        text = "|".join([raw.__module__, raw.__qualname__, jax.__version__, _source_digest(),
                         str(treedef), repr(static),
                         repr([(tuple(x.shape), str(x.dtype)) for x in leaves])])
    except Exception:  # noqa: BLE001  (an unprintable argument: no export)
        return fn(*args)
    if "0x" in repr(static):  # an object printed by address differs in every process
        return fn(*args)
    path = _exports / f"{raw.__name__}-{hashlib.sha256(text.encode()).hexdigest()[:32]}.jaxexport"
    exported = None
    if path.exists():
        try:
            exported = jax.export.deserialize(bytearray(path.read_bytes()))
        except Exception:  # noqa: BLE001  (a damaged or foreign file: export again)
            exported = None
    if exported is None:
        try:
            exported = _export(raw, treedef, static, leaves)
            _write(path, exported.serialize())
        except Exception:  # noqa: BLE001  (not exportable, e.g. no flatbuffers)
            return fn(*args)
    return exported.call(*leaves)


def _export(raw, treedef, static, leaves):
    import re

    import equinox as eqx
    import jax

    def flat(*xs):
        return raw(*eqx.combine(jax.tree.unflatten(treedef, xs), static))

    # LAPACK calls have no cross-version guarantee; the key pins the jax version instead
    disabled = []
    for _ in range(20):
        try:
            return jax.export.export(jax.jit(flat), disabled_checks=disabled)(*leaves)
        except ValueError as e:
            targets = set(re.findall(r"custom_call @(\w+)", str(e)))
            if not targets:
                raise
            disabled += [jax.export.DisabledSafetyCheck.custom_call(t) for t in targets]
    raise RuntimeError("too many custom calls to export")


def _write(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".export-")
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.replace(tmp, path)
