"""Traced programs kept between processes (`jax.export`).

A new process traces and lowers every jitted function again, even where XLA's persistent
cache (set up by the CLI) then skips the compile: for the feature network that is about
2 s per input size on the 2-core CPU, against 0.4 s to read the exported program back and
run it (docs/LAB_NOTES.md, "Traced programs kept between processes"). `kept(fun, ...)` is
`jax.jit(fun, ...)` that, once `keep_in(folder)` has been called (the CLI calls it with
CACHE/programs), writes each new input signature's exported program into the folder and
reads it back in later processes. Without a folder (library use, tests) it is
the plain jit.

A program's key: the function's module and name, the static arguments' repr, the dynamic
arguments' tree structure, shapes and dtypes, the backend and the float64 setting, jax's
version and a hash of fmapjax's own source files, so that no edit to the package ever runs
an old program. Inside a trace (jit, grad, vmap) the plain jit runs: exported programs
carry no derivative here. A function jax cannot export (a custom call without a stability
guarantee, a host callback) runs as the plain jit too.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import inspect
from pathlib import Path

import jax

from fmapjax.files import atomic_write

_folder: Path | None = None


def keep_in(folder) -> None:
    """Keep exported programs in `folder` from now on (None: stop)."""
    global _folder
    _folder = None if folder is None else Path(folder)


@functools.cache
def _serialisable() -> bool:
    return importlib.util.find_spec("flatbuffers") is not None  # jax's serialiser needs it


@functools.cache
def _source_hash() -> str:
    h = hashlib.sha256(f"{jax.__version__} {jax.lib.__version__}".encode())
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
        if _folder is None or not _serialisable() or not set(kwargs) <= set(names):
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
                calls[key] = jax.jit(_exported(fun, len(args), fixed, kwargs, dynamic, key).call)
            except Exception:  # noqa: BLE001 - a program jax cannot export: traced as usual
                calls[key] = None
        if calls[key] is None:
            return jitted(*args, **kwargs)
        return calls[key](*dynamic)

    return run


def _exported(fun, n_args: int, fixed: dict, kwargs: dict, dynamic: list, key: str):
    """The `jax.export.Exported` of `fun` with its static arguments bound (`fixed`: by
    position, `kwargs`), read from the folder, or made for the signature of `dynamic` and
    written there (a folder that cannot be written is passed over: the program is then
    made again next time)."""
    path = _folder / f"{fun.__name__}-{key}.bin"
    if path.exists():
        try:
            return jax.export.deserialize(bytearray(path.read_bytes()))
        except Exception:  # noqa: BLE001 - a truncated or foreign file: make it again
            pass

    def bound(*dyn):
        it = iter(dyn)
        return fun(*(fixed[i] if i in fixed else next(it) for i in range(n_args)), **kwargs)

    exported = jax.export.export(jax.jit(bound))(*dynamic)
    try:
        atomic_write(path, lambda f: f.write(exported.serialize()))
    except OSError:
        pass
    return exported
