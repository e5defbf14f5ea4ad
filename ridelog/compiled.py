"""The kernels' `njit`: numba's JIT, or the ahead-of-time compiled module when one matches the sources.

The kernel modules decorate their functions with this `njit` (same options as numba's). When no valid
compiled module is installed, it is numba's `njit` and a kernel is a numba dispatcher. When one is, a
kernel is a `Kernel`: its calls from Python go to the module's export if the arguments match the exported
signature exactly (dtype, dimensions, C order, writability, tuple classes and arity, scalar kinds; checked
with numpy alone, since the compiled code checks nothing), else to a numba dispatcher made on first need.
numba (and LLVM) is imported only then; a kernel compiled by the JIT that calls another sees that
kernel's dispatcher (`Kernel._numba_type_`).

The module is made by `ridelog build-kernels` (ridelog.compiled_build) and lives, with its manifest
``kernels.json``, in ``ridelog/__pycache__/kernels/`` if the package directory is writable, else in
``$XDG_CACHE_HOME/ridelog/kernels/`` (``~/.cache``). The manifest names the module, a digest of the
Python and numpy versions (another: the module is not loaded), the sha256 of each source file, and per
kernel the files its compiled code comes from (its module, its callees', its globals'): a kernel one of
whose files changed since the build is left to the JIT. ``RIDELOG_KERNELS=jit`` ignores any module; ``RIDELOG_KERNELS=DIR``
reads the module from DIR only.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

#: The manifest's file name in the module's directory.
MANIFEST = "kernels.json"
#: The manifest's layout; another is ignored.
FORMAT = 1

_UNSET = object()
_loaded: Any = _UNSET  # the loaded `CompiledKernels`, None for the JIT


def kernel_dirs() -> list[Path]:
    """Where the compiled module is looked for, in order (``RIDELOG_KERNELS``: one directory, or none)."""
    chosen = os.environ.get("RIDELOG_KERNELS", "")
    if chosen == "jit":
        return []
    if chosen:
        return [Path(chosen)]
    return [package_kernel_dir(), user_kernel_dir()]


def package_kernel_dir() -> Path:
    return Path(__file__).resolve().parent / "__pycache__" / "kernels"


def user_kernel_dir() -> Path:
    cache = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(cache) / "ridelog" / "kernels"


def install_dir() -> Path:
    """Where `ridelog build-kernels` puts the module: ``RIDELOG_KERNELS`` if a directory, else the
    package's ``__pycache__`` if writable, else the user cache."""
    chosen = os.environ.get("RIDELOG_KERNELS", "")
    if chosen and chosen != "jit":
        return Path(chosen)
    package = package_kernel_dir()
    parent = package.parent if package.parent.exists() else package.parent.parent
    return package if os.access(parent, os.W_OK) else user_kernel_dir()


def environment_digest() -> str:
    """sha256 of what every export depends on besides its sources: the interpreter, numpy, the machine and
    the package's location."""
    import numpy

    return hashlib.sha256(json.dumps([FORMAT, sys.version, sys.implementation.cache_tag, numpy.__version__, os.uname().machine,
                                      str(Path(__file__).resolve().parent)]).encode()).hexdigest()


def file_digest(path: str) -> str | None:
    """sha256 of a source file's bytes; None if it cannot be read."""
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


class CompiledKernels:
    """A loaded compiled module and, per kernel (``module.qualname``) whose sources are unchanged, its
    export; `stale`: the kernels compiled from sources changed since (and those the build found edited)."""

    def __init__(self, module: Any, kernels: dict[str, dict], directory: Path, stale: list[str]):
        self.module, self.kernels, self.directory, self.stale = module, kernels, directory, stale

    def export_of(self, name: str) -> tuple[Callable, Callable[[tuple], bool], str | None] | None:
        entry = self.kernels.get(name)
        if entry is None:
            return None
        return getattr(self.module, entry["export"]), arguments_check(entry["args"]), entry.get("returns")


def load(directory: Path) -> CompiledKernels | None:
    """The compiled module in `directory` with the exports whose source files (the kernel's module, its
    callees', its globals') are as they were compiled; None if there is none, or the environment differs."""
    try:
        manifest = json.loads((directory / MANIFEST).read_text())
        if manifest.get("format") != FORMAT or manifest["environment"] != environment_digest():
            return None
        changed = {path for path, digest in manifest["files"].items() if file_digest(path) != digest}
        kernels = {name: entry for name, entry in manifest["kernels"].items() if not changed.intersection(entry["sources"])}
        if not kernels:
            return None
        import importlib.util

        spec = importlib.util.spec_from_file_location(manifest["module"], directory / manifest["file"])
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    except (OSError, ValueError, KeyError, TypeError, AttributeError, ImportError):
        return None
    stale = sorted(set(manifest["kernels"]) - set(kernels)) + manifest.get("edited", [])
    return CompiledKernels(module, kernels, directory, stale)


def compiled_kernels() -> CompiledKernels | None:
    """The compiled module used by this process (looked for once), None for the JIT."""
    global _loaded
    if _loaded is _UNSET:
        _loaded = None
        for directory in kernel_dirs():
            _loaded = load(directory)
            if _loaded is not None:
                break
    return _loaded


def use_jit() -> bool:
    """Make this process use the JIT for every kernel (the build); False if kernels were loaded compiled already."""
    global _loaded
    if _loaded is _UNSET:
        _loaded = None
    return _loaded is None


def njit(*args, **options):
    """numba's `njit` (``@njit``, ``@njit(cache=True)``), or a `Kernel` when a compiled module is loaded."""
    if args and callable(args[0]) and not options and len(args) == 1:
        return njit()(args[0])
    kernels = compiled_kernels()
    if kernels is None or args:
        import numba

        return numba.njit(*args, **options)

    def decorate(py_func: Callable) -> Kernel:
        return Kernel(py_func, options, kernels.export_of(f"{py_func.__module__}.{py_func.__qualname__}"))

    return decorate


class Kernel:
    """A kernel called from Python: the compiled export for matching arguments, else numba's dispatcher
    (made on first need; every other attribute is the dispatcher's)."""

    def __init__(self, py_func: Callable, options: dict, export: tuple[Callable, Callable[[tuple], bool], str | None] | None):
        functools.update_wrapper(self, py_func)
        self.py_func = py_func
        self._options = options
        self._dispatcher = None
        self._export, self._accepts, self._returns = export if export is not None else (None, None, None)
        self._returns_class = None

    def __call__(self, *args, **kwargs):
        if self._accepts is not None and not kwargs and self._accepts(args):
            result = self._export(*args)
            if self._returns is None:
                return result
            if self._returns_class is None:
                module, _, qualname = self._returns.rpartition(":")
                self._returns_class = functools.reduce(getattr, qualname.split("."), sys.modules[module])
            return self._returns_class(*result)
        return self.dispatcher(*args, **kwargs)

    @property
    def compiled(self) -> bool:
        """Whether the kernel has a compiled export (its calls with matching arguments skip the JIT)."""
        return self._export is not None

    @property
    def dispatcher(self):
        """The numba dispatcher of the kernel (numba imported on first use)."""
        if self._dispatcher is None:
            import numba

            self._dispatcher = numba.njit(**self._options)(self.py_func)
        return self._dispatcher

    @property
    def _numba_type_(self):  # numba's typeof: a kernel called from JIT code is its dispatcher
        return self.dispatcher._numba_type_

    def __getattr__(self, name: str):
        if name.startswith("__") or name in ("_dispatcher", "py_func", "_options"):
            raise AttributeError(name)
        return getattr(self.dispatcher, name)

    def __reduce__(self):
        return functools.reduce, (getattr, self.__qualname__.split("."), sys.modules[self.__module__])

    def __repr__(self) -> str:
        return f"<Kernel {self.__module__}.{self.__qualname__} ({'compiled' if self.compiled else 'JIT'})>"




def arguments_check(specs: Sequence[dict]) -> Callable[[tuple], bool]:
    """A predicate on a call's arguments: True if each matches its spec (the manifest's ``args``) exactly."""
    checks = [_check(spec) for spec in specs]
    count = len(checks)

    def accepts(args: tuple) -> bool:
        if len(args) != count:
            return False
        for check, value in zip(checks, args):
            if not check(value):
                return False
        return True

    return accepts


def _check(spec: dict) -> Callable[[Any], bool]:
    import numpy as np

    # the Python types numba types as each scalar kind (an int is int64, a float float64, a bool boolean)
    scalars = {"int64": (int, np.int64), "float64": (float, np.float64), "bool": (bool, np.bool_)}

    kind = spec["kind"]
    if kind == "array":
        dtype, ndim, layout, readonly = np.dtype(spec["dtype"]), spec["ndim"], spec["layout"], spec["readonly"]

        def array(a) -> bool:
            if type(a) is not np.ndarray or a.dtype != dtype or a.ndim != ndim:
                return False
            flags = a.flags
            if not flags.aligned or not (readonly or flags.writeable):
                return False
            return layout == "A" or (flags.c_contiguous if layout == "C" else flags.f_contiguous)

        return array
    if kind == "scalar":
        accepted = scalars.get(spec["type"]) or (np.dtype(spec["type"]).type,)
        return lambda v: type(v) in accepted
    if kind == "tuple":
        items = [_check(item) for item in spec["items"]]
        named = spec.get("class")
        module, _, qualname = named.rpartition(":") if named else ("builtins", "", "tuple")

        def tuple_(v) -> bool:
            cls = type(v)
            if cls.__qualname__ != qualname or cls.__module__ != module or len(v) != len(items):
                return False
            for check, item in zip(items, v):
                if not check(item):
                    return False
            return True

        return tuple_
    raise ValueError(f"unknown argument kind {kind!r}")
