"""Compiled programs kept between processes.

A new process traces, lowers and compiles every jitted function again. XLA's persistent
cache (set up by the CLI) skips the compile but not the tracing and lowering: for the
feature network that is about 2 s per input size on the 2-core CPU (docs/LAB_NOTES.md,
"Traced programs kept between processes"), and even a program kept as a `jax.export`ed
module is lowered again and hashed before the cache finds its executable. `kept(fun, ...)`
is `jax.jit(fun, ...)` that, once `keep_in(folder)` has been called (the CLI calls it with
CACHE/programs), writes each new input signature's compiled executable into the folder
(`jax.experimental.serialize_executable`) and loads it back in later processes: no
tracing, lowering or compiling there. Without a folder (library use, tests) it is the
plain jit.

A program's key: the function's module and name, the static arguments' repr, the dynamic
arguments' tree structure, shapes and dtypes, the backend and its version, the machine
and its CPU's instruction sets, the float64 setting, jax's version and a hash of fmapjax's
own source files, so that no edit to the package ever runs an old program. Inside a trace (jit, grad, vmap) the plain
jit runs: kept programs carry no derivative here. A function whose executable cannot be
serialised (a host callback) runs as the plain jit too. A kept file is an executable:
load only a folder you wrote (as for XLA's own cache).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import inspect
import pickle
import platform
from pathlib import Path

import jax

from fmapjax.files import atomic_write

_folder: Path | None = None


def keep_in(folder) -> None:
    """Keep exported programs in `folder` from now on (None: stop)."""
    global _folder
    _folder = None if folder is None else Path(folder)


def _cpu_flags() -> str:
    """The CPU's instruction-set flags (Linux; '' elsewhere): XLA compiles for the host's,
    so a cache folder copied to an older CPU must not find its programs."""
    try:
        with open("/proc/cpuinfo") as f:
            return next((line for line in f if line.startswith("flags")), "")
    except OSError:
        return ""


@functools.cache
def _source_hash() -> str:
    """A hash of what every kept program depends on beyond its arguments: jax and its
    backend's versions, the machine, its CPU's flags and fmapjax's source files."""
    h = hashlib.sha256(f"{jax.__version__} {jax.lib.__version__} "
                       f"{jax.devices()[0].client.platform_version} {platform.machine()} "
                       f"{_cpu_flags()}".encode())
    for path in sorted(Path(__file__).parent.rglob("*.py")):
        h.update(path.read_bytes())
    return h.hexdigest()


def _signature(leaves) -> tuple | None:
    """((shape, dtype), ...) of concrete array leaves; None where one is a tracer or has
    no shape (a Python number: its weak type would not survive the export)."""
    out = []
    for x in leaves:
        if isinstance(x, jax.core.Tracer) or not hasattr(x, "shape") or not hasattr(x, "dtype"):
            return None
        out.append((tuple(x.shape), str(x.dtype)))
    return tuple(out)


def kept(fun=None, *, static_argnums=(), static_argnames=()):
    """`jax.jit(fun, static_argnums=..., static_argnames=...)` whose programs are kept
    between processes once `keep_in` names a folder (see the module docstring). Keyword
    arguments must be static ones; positional Python numbers are bound as constants."""
    if fun is None:
        return functools.partial(kept, static_argnums=static_argnums,
                                 static_argnames=static_argnames)
    static = (static_argnums,) if isinstance(static_argnums, int) else tuple(static_argnums)
    names = (static_argnames,) if isinstance(static_argnames, str) else tuple(static_argnames)
    # jax.jit infers either list from the other only where that one is left out (None)
    jitted = jax.jit(fun, static_argnums=static or None, static_argnames=names or None)
    params = list(inspect.signature(fun).parameters)
    static = set(static) | {params.index(n) for n in names if n in params}
    calls = {}

    @functools.wraps(fun)
    def run(*args, **kwargs):
        if _folder is None or not set(kwargs) <= set(names):
            return jitted(*args, **kwargs)
        fixed = {i: a for i, a in enumerate(args)
                 if i in static or isinstance(a, (bool, int, float))}
        dynamic = [a for i, a in enumerate(args) if i not in fixed]
        leaves, tree = jax.tree_util.tree_flatten(dynamic)
        signature = _signature(leaves)
        if signature is None:
            return jitted(*args, **kwargs)
        text = repr((fun.__module__, fun.__qualname__, sorted(fixed.items()),
                     sorted(kwargs.items()), str(tree), signature, jax.default_backend(),
                     bool(jax.config.jax_enable_x64), _source_hash()))
        key = hashlib.sha256(text.encode()).hexdigest()[:40]
        if key not in calls:
            try:
                calls[key] = _compiled(fun, len(args), fixed, kwargs, dynamic, key)
            except Exception:  # noqa: BLE001 - a program jax cannot compile ahead: as usual
                calls[key] = None
        if calls[key] is None:
            return jitted(*args, **kwargs)
        return calls[key](*dynamic)

    return run


@functools.cache
def _lapack_ready() -> None:
    # jaxlib points its LAPACK kernels at SciPy's when it lowers a program that calls one;
    # a loaded executable skips the lowering and would call null kernels (a segfault, as
    # jax-ml/jax#29610 was for jax.export). No public call does it short of lowering a
    # program (0.2 s); where this private one is gone, the import fails and `kept` runs
    # the plain jit.
    from jax._src.lib import lapack

    lapack._lapack.initialize()


_HIT = "/jax/compilation_cache/cache_hits"


@functools.cache
def _xla_cache_hits() -> list:
    """[n]: how many programs XLA's persistent cache has served in this process so far."""
    hits = [0]

    def count(event: str, **_):
        if event == _HIT:
            hits[0] += 1

    jax.monitoring.register_event_listener(count)
    return hits


@contextlib.contextmanager
def _not_kept_by_xla():
    """XLA's persistent cache (the CLI's CACHE/xla) writes no entry inside: a kept program
    must be compiled, not read back from there, since an executable XLA:CPU read back
    serialises without its code (jax 0.10.2: "Function ... not found" when the next
    process runs it). Kept programs are then never in that cache to be read back."""
    name = "jax_persistent_cache_min_compile_time_secs"
    keep = getattr(jax.config, name)
    jax.config.update(name, float("inf"))
    try:
        yield
    finally:
        jax.config.update(name, keep)


def _compiled(fun, n_args: int, fixed: dict, kwargs: dict, dynamic: list, key: str):
    """The compiled `fun` (a `jax.stages.Compiled`) with its static arguments bound
    (`fixed`: by position, `kwargs`), loaded from the folder, or compiled for the signature
    of `dynamic` and written there (passed over where it cannot be serialised or the
    folder cannot be written: it is then compiled again next time)."""
    from jax.experimental import serialize_executable

    path = _folder / f"{fun.__name__}-{key}.bin"
    if path.exists():
        _lapack_ready()
        try:
            return serialize_executable.deserialize_and_load(*pickle.loads(path.read_bytes()))
        except Exception:  # noqa: BLE001 - a truncated or foreign file: compile it again
            pass

    def bound(*dyn):
        it = iter(dyn)
        return fun(*(fixed[i] if i in fixed else next(it) for i in range(n_args)), **kwargs)

    hits = _xla_cache_hits()
    before = hits[0]
    with _not_kept_by_xla():
        compiled = jax.jit(bound).lower(*dynamic).compile()
    # An entry written outside `_not_kept_by_xla` (another tool's, in a shared
    # JAX_COMPILATION_CACHE_DIR) was read back: it runs, but would not serialise.
    if hits[0] > before:
        return compiled
    try:
        blob = pickle.dumps(serialize_executable.serialize(compiled))
        atomic_write(path, lambda f: f.write(blob))
    except Exception:  # noqa: BLE001 - not serialisable (a host callback), or not writable
        pass
    return compiled
