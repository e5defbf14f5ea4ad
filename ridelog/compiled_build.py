"""`ridelog build-kernels`: the kernels called from Python compiled ahead of time (numba.pycc) into the
module that ridelog.compiled loads.

The exported signatures are the ones real replays use: the rough-road and bump logs are recorded in a
temporary directory and replayed with the JIT (RUNS: the main job's replays: the default estimators,
them and kinetic-full with accelerometers, kinetic-full with the wheel states, the smoother, UKF and
kinetic-adaptive; kinetic-full with the Padé delay), recording the argument types of every kernel call
made from Python. Per kernel, its most frequent signature is exported (readonly arrays as writable ones;
readonly arrays are accepted at the positions where the JIT compiled them readonly, which it does only
if the kernel does not write them). A kernel returning a NamedTuple is exported through a wrapper
returning a plain tuple (the class is rebuilt in Python: boxing it in the module would import its module
and numba). A kernel whose signature the loader cannot check, or that fails to compile, is left to the
JIT with a note. Needs a C compiler and the Python headers; the JIT keeps working without them.
"""

from __future__ import annotations

import ast
import collections
import dataclasses
import inspect
import json
import os
import shutil
import sys
import sysconfig
import tempfile
import time
import types as pytypes
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from ridelog import compiled
from ridelog.errors import RidelogFailure

#: The replays whose kernel calls are exported: (scenario, estimators, settings file in data/estimators[,
#: changes to its [kinetic_full] table]).
#: The scenarios' own lengths: their logs' blocks span one chunk (readonly bytes) or several (copied).
RUNS = (
    ("rough-road", ("kinetic", "kinematic", "direct"), "rough-road.toml"),
    ("rough-road", ("kinetic", "kinematic", "direct", "kinetic-full"), "accelerometer.toml"),
    ("rough-road", ("kinetic-full",), "kinetic-full-wheel-state.toml"),
    ("bump", ("kinetic", "kinematic", "direct"), "bump.toml"),
    ("bump", ("kinetic", "kinematic", "direct", "kinetic-full"), "bump-accelerometer.toml"),
    ("rough-road", ("kinetic-smoother", "kinetic-ukf", "kinetic-adaptive"), "rough-road.toml"),
    ("rough-road", ("kinetic-full",), "accelerometer.toml", {"delay": "pade"}),  # its interval tables
)


def capture_digest() -> str:
    """What the exported signatures depend on besides the kernels' sources: RUNS and the settings files they
    replay with (sha256). A build records it in the manifest; a different one calls for a new build."""
    import hashlib

    from ridelog.paths import ESTIMATOR_DIR

    digest = hashlib.sha256(repr(RUNS).encode())
    for name in sorted({run[2] for run in RUNS}):
        digest.update(name.encode() + b"\0" + (ESTIMATOR_DIR / name).read_bytes())
    return digest.hexdigest()


def captured_as_now(directory: Path) -> bool:
    """Whether the module in `directory` was captured from the capture runs and settings as they are now."""
    try:
        manifest = json.loads((directory / compiled.MANIFEST).read_text())
    except (OSError, ValueError):
        return False
    return manifest.get("captured") == capture_digest()


@dataclass(frozen=True)
class Export:
    """One kernel's export: its numba signature, the function compiled and the loader's manifest entry."""

    kernel: str  # module.qualname
    name: str  # the export's name in the module
    signature: object  # numba Signature
    py_func: Callable
    entry: dict


def _note(message: str) -> None:
    print(f"build-kernels: {message}", file=sys.stderr, flush=True)


def check_toolchain() -> None:
    """A one-line RidelogFailure if the C compiler or the Python headers are missing."""
    compiler = os.environ.get("CC", "cc").split()[0]
    if shutil.which(compiler) is None and shutil.which("gcc") is None:
        raise RidelogFailure("cannot compile the kernels: no C compiler (cc/gcc) found; "
                             "the JIT is used (install gcc and the Python headers, e.g. apt-get install gcc python3-dev)")
    include = Path(sysconfig.get_paths()["include"]) / "Python.h"
    if not include.exists():
        raise RidelogFailure(f"cannot compile the kernels: no Python headers ({include} missing); "
                             "the JIT is used (install them, e.g. apt-get install python3-dev)")
    try:
        with warnings.catch_warnings():  # numba.pycc is "pending deprecation" (numba >= 0.57), with no replacement yet
            warnings.simplefilter("ignore")
            import numba.pycc  # noqa: F401
        import setuptools  # noqa: F401
    except ImportError as exc:
        raise RidelogFailure(f"cannot compile the kernels: {exc}; the JIT is used") from None


def capture_calls(work: Path) -> dict[str, collections.Counter]:
    """Argument types of every kernel call from Python in the replays of RUNS (JIT), per kernel."""
    from numba.core.dispatcher import Dispatcher

    from ridelog.api import record, replay
    from ridelog.estimator.config import load_settings
    from ridelog.paths import ESTIMATOR_DIR

    calls: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    had_call = "__call__" in vars(Dispatcher)
    base = Dispatcher.__call__

    def recording_call(self, *args, **kwargs):
        name = f"{self.py_func.__module__}.{self.py_func.__qualname__}"
        if not kwargs and name.startswith("ridelog."):
            calls[name][tuple(self.typeof_pyval(a) for a in args)] += 1
        return base(self, *args, **kwargs)

    logs = {}
    for scenario in dict.fromkeys(run[0] for run in RUNS):
        _note(f"recording {scenario}")
        logs[scenario] = record(scenario, work / f"{scenario}.mcap")
    Dispatcher.__call__ = recording_call
    try:
        for scenario, estimators, settings, *kinetic_full in RUNS:
            changes = kinetic_full[0] if kinetic_full else {}
            shown = settings + "".join(f", {key} = {value!r}" for key, value in changes.items())
            _note(f"replaying {scenario} through {', '.join(estimators)} ({shown}) with the JIT")
            chosen = load_settings(ESTIMATOR_DIR / settings)
            if changes:  # a variant of the file's [kinetic_full] table
                chosen = dataclasses.replace(chosen, kinetic_full=dataclasses.replace(chosen.kinetic_full, **changes))
            replay(logs[scenario], estimators, settings=chosen, output=work / "results.parquet", results=False)
    finally:
        if had_call:
            Dispatcher.__call__ = base
        else:
            del Dispatcher.__call__
    return calls


class Unsupported(Exception):
    """A type the loader cannot check or the module cannot return."""


def argument_spec(variants: list) -> dict:
    """The manifest's spec of one argument from its numba types in the captured calls (same but for readonly)."""
    from numba.core import types
    from numba.np.numpy_support import as_dtype

    t = variants[0]
    if isinstance(t, types.Array):
        if not t.aligned:
            raise Unsupported(f"unaligned array {t}")
        return {"kind": "array", "dtype": as_dtype(t.dtype).str, "ndim": t.ndim, "layout": t.layout,
                "readonly": any(not v.mutable for v in variants)}
    if isinstance(t, types.Boolean):
        return {"kind": "scalar", "type": "bool"}
    if isinstance(t, (types.Integer, types.Float)):
        return {"kind": "scalar", "type": str(t)}
    if isinstance(t, types.BaseTuple):
        cls = t.instance_class if isinstance(t, types.BaseNamedTuple) else None
        return {"kind": "tuple", "class": f"{cls.__module__}:{cls.__qualname__}" if cls else None,
                "items": [argument_spec([v.types[i] for v in variants]) for i in range(len(t.types))]}
    raise Unsupported(f"argument type {t}")


def _contains_named_tuple(t) -> bool:
    from numba.core import types

    return isinstance(t, types.BaseNamedTuple) or (isinstance(t, types.BaseTuple) and any(map(_contains_named_tuple, t.types)))


def plan_export(index: int, kernel: str, counter: collections.Counter, dispatcher) -> Export:
    """The export of one kernel: its most frequent captured signature (readonly arrays merged into writable)."""
    from numba import njit
    from numba.core import types

    merged: dict[tuple, list] = collections.defaultdict(list)
    counts: collections.Counter = collections.Counter()
    for sig, n in counter.items():
        writable = tuple(t.copy(readonly=False) if isinstance(t, types.Array) and not t.mutable else t for t in sig)
        merged[writable].append(sig)
        counts[writable] += n
    (argtys, _), *others = counts.most_common()
    if others:
        _note(f"{kernel}: {len(others)} other signature(s) left to the JIT")
    entry = {"args": [argument_spec(list(position)) for position in zip(*merged[argtys])] if argtys else []}
    dispatcher.compile(argtys)
    ret = dispatcher.overloads[argtys].signature.return_type
    name = f"k{index}_{kernel.rpartition('.')[2].lstrip('_')}"
    py_func = dispatcher.py_func
    if isinstance(ret, types.BaseNamedTuple):
        if any(map(_contains_named_tuple, ret.types)):
            raise Unsupported(f"nested NamedTuple return {ret}")
        cls = ret.instance_class
        entry["returns"] = f"{cls.__module__}:{cls.__qualname__}"
        params = ", ".join(f"a{i}" for i in range(len(argtys)))
        items = "".join(f"r[{i}], " for i in range(len(ret.types)))
        namespace = {"kernel": dispatcher, "__name__": __name__}
        exec(f"def plain_{name}({params}):\n    r = kernel({params})\n    return ({items})\n", namespace)  # noqa: S102
        py_func = namespace[f"plain_{name}"]
        wrapper = njit(py_func)
        wrapper.compile(argtys)
        ret = wrapper.overloads[argtys].signature.return_type
    elif _contains_named_tuple(ret):
        raise Unsupported(f"NamedTuple inside the return {ret}")
    entry["export"] = name
    entry["sources"] = sorted(kernel_sources(dispatcher))
    return Export(kernel, name, ret(*argtys), py_func, entry)


def _code_names(code: pytypes.CodeType) -> Iterator[str]:
    yield from code.co_names
    for const in code.co_consts:
        if isinstance(const, pytypes.CodeType):
            yield from _code_names(const)


def _origin(module_name: str, name: str, seen: frozenset = frozenset()) -> str:
    """The module whose source defines `name` as `module_name` binds it (following ``from X import name``)."""
    module = sys.modules.get(module_name)
    if module is None or not getattr(module, "__file__", None) or module_name in seen:
        return module_name
    for node in ast.walk(ast.parse(Path(module.__file__).read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:
                if (alias.asname or alias.name) == name and node.module.startswith("ridelog"):
                    return _origin(node.module, alias.name, seen | {module_name})
    return module_name


def kernel_sources(dispatcher, seen: set | None = None) -> set[str]:
    """The source files a kernel's compiled code comes from: its module, the ridelog module each global it
    reads comes from (functions, classes and modules by their module; other values by the module defining
    them, through ``from X import name``), and the same for the kernels it calls."""
    seen = set() if seen is None else seen
    func = dispatcher.py_func
    if func in seen:
        return set()
    seen.add(func)
    origins, files = {func.__module__}, set()
    for name in set(_code_names(func.__code__)):
        if name not in func.__globals__:
            continue
        value = func.__globals__[name]
        if isinstance(value, pytypes.ModuleType):
            origins.add(value.__name__)
        elif hasattr(value, "py_func"):
            files |= kernel_sources(value, seen)
        elif inspect.isclass(value) or inspect.isfunction(value):
            origins.add(value.__module__)
        else:
            origins.add(_origin(func.__module__, name))
    files.update(str(Path(sys.modules[m].__file__).resolve()) for m in origins
                 if m.startswith("ridelog") and getattr(sys.modules.get(m), "__file__", None))
    return files


def ridelog_dispatchers() -> dict[str, object]:
    """Every numba dispatcher defined in an imported ridelog module, by module.qualname."""
    from numba.core.dispatcher import Dispatcher

    found = {}
    for module_name, module in list(sys.modules.items()):
        if not module_name.startswith("ridelog") or module is None:
            continue
        for value in vars(module).values():
            if isinstance(value, Dispatcher) and value.py_func.__module__ == module_name:
                found[f"{module_name}.{value.py_func.__qualname__}"] = value
    return found


def _compile(module_name: str, exports: list[Export], output: Path) -> Path:
    from numba.pycc import CC

    cc = CC(module_name)
    cc.output_dir = str(output)
    cc.target_cpu = ""  # generic: the module runs on any CPU of the architecture (and is bit-identical to the JIT)
    cc.verbose = False
    for export in exports:
        cc.export(export.name, export.signature)(export.py_func)
    cc.compile()
    (path,) = output.glob(f"{module_name}*")
    return path


def compile_module(module_name: str, exports: list[Export], output: Path) -> tuple[Path, list[Export]]:
    """Compile the exports into one module; if that fails, each alone to find the ones that fail (left out)."""
    try:
        return _compile(module_name, exports, output), exports
    except Exception as exc:  # noqa: BLE001  # numba's and the compiler's errors alike
        _note(f"the module failed to compile ({type(exc).__name__}); compiling each kernel alone")
    kept = []
    for export in exports:
        with tempfile.TemporaryDirectory() as scratch:
            try:
                _compile(f"{module_name}_probe", [export], Path(scratch))
                kept.append(export)
            except Exception as exc:  # noqa: BLE001
                _note(f"{export.kernel}: left to the JIT (does not compile ahead of time: {type(exc).__name__}: {str(exc)[:200]})")
    if not kept:
        raise RidelogFailure("no kernel compiled ahead of time; the JIT is used")
    return _compile(module_name, kept, output), kept


def up_to_date(directory: Path) -> bool:
    return compiled.load(directory) is not None


def _modified_since(path: str, time_ns: int) -> bool:
    try:
        return os.stat(path).st_mtime_ns >= time_ns
    except OSError:
        return True


def build(directory: Path | None = None) -> tuple[Path, list[str], list[str]]:
    """Capture, compile and install the module into `directory` (default `compiled.install_dir()`).
    Returns (module path, kernels compiled, kernels left to the JIT)."""
    check_toolchain()
    if not compiled.use_jit():
        raise RidelogFailure("the kernels were loaded compiled in this process; build them in a new one")
    directory = directory or compiled.install_dir()
    start, start_ns = time.perf_counter(), time.time_ns()
    captured = capture_digest()  # before the capture: an edit of RUNS' settings during it shows at the next build
    with tempfile.TemporaryDirectory(prefix="ridelog-kernels-") as tmp:
        work = Path(tmp)
        calls = capture_calls(work)
        dispatchers = ridelog_dispatchers()
        exports, left = [], []
        for kernel, counter in sorted(calls.items()):
            dispatcher = dispatchers.get(kernel)
            if dispatcher is None:
                continue
            try:
                exports.append(plan_export(len(exports), kernel, counter, dispatcher))
            except Unsupported as exc:
                _note(f"{kernel}: left to the JIT ({exc})")
                left.append(kernel)
            except Exception as exc:  # noqa: BLE001  # a kernel that no longer compiles for its captured types
                _note(f"{kernel}: left to the JIT ({type(exc).__name__}: {str(exc)[:200]})")
                left.append(kernel)
        if not exports:
            raise RidelogFailure("no kernel call captured; nothing to compile")
        module_name = f"ridelog_kernels_{os.urandom(6).hex()}"
        _note(f"compiling {len(exports)} kernels into {module_name} (numba.pycc, ~30 s)")
        path, kept = compile_module(module_name, exports, work / "out")
        left += [e.kernel for e in exports if e not in kept]
        directory.mkdir(parents=True, exist_ok=True)
        installed = directory / path.name
        shutil.copyfile(path, installed)
    edited = {e.kernel for e in kept if any(_modified_since(path, start_ns) for path in e.entry["sources"])}
    for kernel in sorted(edited):
        _note(f"{kernel}: left to the JIT (a source file changed during the build; build again)")
    kept = [e for e in kept if e.kernel not in edited]
    left += sorted(edited)
    files = sorted({path for e in kept for path in e.entry["sources"]})
    manifest = {"format": compiled.FORMAT, "module": module_name, "file": installed.name,
                "environment": compiled.environment_digest(), "files": {path: compiled.file_digest(path) for path in files},
                "kernels": {e.kernel: e.entry for e in kept}, "edited": sorted(edited), "captured": captured}
    partial = directory / f".{compiled.MANIFEST}.{os.getpid()}"
    partial.write_text(json.dumps(manifest, indent=1) + "\n")
    os.replace(partial, directory / compiled.MANIFEST)
    for old in directory.glob("ridelog_kernels_*"):
        if old != installed:
            old.unlink(missing_ok=True)
    _note(f"done in {time.perf_counter() - start:.0f} s")
    return installed, [e.kernel for e in kept], left
