"""The ahead-of-time compiled kernels (ridelog.compiled, `ridelog build-kernels`): the same replays as the
JIT, never a stale module, the JIT for any call the export does not match, no numba in a replay.

The tests that need the compiled module use the installed one (scripts/setup.sh builds it, so CI has
it), else build one into a temporary directory; they are skipped only when no module can be built (no C
compiler or Python headers: `compiled_build.check_toolchain`)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numba
import numpy as np
import pytest
from numba.core import types

from ridelog import compiled
from ridelog.compiled_build import argument_spec
from ridelog.errors import RidelogFailure

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def kernel_dir(tmp_path_factory) -> Path:
    """A directory holding a compiled module that matches the sources."""
    installed = compiled.install_dir()
    if compiled.load(installed) is not None:
        return installed
    from ridelog.compiled_build import check_toolchain

    try:
        check_toolchain()
    except RidelogFailure as exc:
        pytest.skip(f"no compiled kernels can be built here: {exc}")
    directory = tmp_path_factory.mktemp("kernels")
    subprocess.run([sys.executable, "-m", "ridelog.cli", "build-kernels", "-q"], check=True,
                   env={**os.environ, "RIDELOG_KERNELS": str(directory)}, capture_output=True)
    return directory


def _python(code: str, kernels: str | Path, cwd: Path) -> dict:
    """Run code in a new interpreter with RIDELOG_KERNELS=kernels; the JSON its last line prints."""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=cwd,
                         env={**os.environ, "RIDELOG_KERNELS": str(kernels)})
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.splitlines()[-1])


_REPLAY = """
import contextlib, io, json, sys
from ridelog.cli import main
text = io.StringIO()
with contextlib.redirect_stdout(text):
    main(["replay", {log!r}, "-o", {out!r}, "--no-progress", *{extra!r}])
print(json.dumps({{"digest": text.getvalue().split()[-1], "numba": "numba" in sys.modules, "llvmlite": "llvmlite" in sys.modules}}))
"""


@pytest.mark.slow
@pytest.mark.parametrize("extra", [[], ["--config", str(ROOT / "data" / "estimators" / "bump-accelerometer.toml"),
                                        "--estimator", "kinetic", "--estimator", "kinetic-full"]], ids=["default", "kinetic-full"])
def test_a_replay_through_the_compiled_kernels_is_the_jit_replay_bit_for_bit_without_numba(kernel_dir, bump_log, tmp_path, extra):
    runs = {}
    for mode in (kernel_dir, "jit"):
        name = "aot" if mode == kernel_dir else "jit"
        out = tmp_path / f"{name}.parquet"
        runs[name] = _python(_REPLAY.format(log=str(bump_log), out=str(out), extra=extra), mode, tmp_path)
        runs[name]["parquet"] = out.read_bytes()
    assert runs["aot"]["digest"] == runs["jit"]["digest"]
    assert runs["aot"]["parquet"] == runs["jit"]["parquet"]
    if not extra:
        assert runs["aot"]["digest"] == "0c4a2cbdde2ad318"
        assert not runs["aot"]["numba"] and not runs["aot"]["llvmlite"]  # every kernel of the default replay compiled
    assert runs["jit"]["numba"]


_CALLS = """
import json, sys
import numpy as np
from ridelog.estimator import kernels
rng = np.random.default_rng(3)
E = rng.normal(size=(6, 5))
A = rng.normal(size=(6, 5, 5))
P = A @ A.transpose(0, 2, 1) + 5 * np.eye(5)
results = {"compiled": kernels.normalized_squared_errors.compiled}
results["matching"] = kernels.normalized_squared_errors(E, P).tolist()
results["numba_after_matching"] = "numba" in sys.modules
readonly = E.copy()
readonly.setflags(write=False)
for name, (e, p) in {"float32": (E.astype(np.float32), P), "fortran": (np.asfortranarray(E), P), "list": (E.tolist(), P),
                     "readonly": (readonly, P), "strided": (np.repeat(E, 2, axis=0)[::2], P),
                     "3d": (E[None], P)}.items():
    try:
        results[name] = np.asarray(kernels.normalized_squared_errors(e, p)).tolist()
    except Exception as exc:
        results[name] = type(exc).__name__
results["numba_after"] = "numba" in sys.modules
print(json.dumps(results))
"""


@pytest.mark.slow
def test_a_call_the_export_does_not_match_goes_to_the_jit(kernel_dir, tmp_path):
    """float32, Fortran order, a readonly array (not captured readonly), a strided view: the JIT's result
    (e_iᵀ P_i⁻¹ e_i by numpy); a list, a wrong rank: the JIT's typing error, no crash."""
    got = _python(_CALLS, kernel_dir, tmp_path)
    rng = np.random.default_rng(3)
    E = rng.normal(size=(6, 5))
    A = rng.normal(size=(6, 5, 5))
    P = A @ A.transpose(0, 2, 1) + 5 * np.eye(5)
    expected = np.einsum("ki,ki->k", E, np.linalg.solve(P, E[..., None])[..., 0])
    assert got["compiled"] and not got["numba_after_matching"]
    np.testing.assert_allclose(got["matching"], expected, rtol=1e-12)
    for name in ("float32", "fortran", "readonly", "strided"):
        np.testing.assert_allclose(got[name], expected, rtol=1e-5 if name == "float32" else 1e-12, err_msg=name)
    assert got["list"] == got["3d"] == "TypingError"  # the JIT's, not a crash
    assert got["numba_after"]


@pytest.mark.slow
def test_a_kernel_compiled_from_other_sources_is_never_used(kernel_dir, tmp_path):
    """A source file's digest differs (as after an edit): the kernels compiled from it are left to the JIT,
    the others stay compiled; another environment (Python, numpy): nothing is loaded."""
    manifest = json.loads((kernel_dir / compiled.MANIFEST).read_text())
    kernels_file = str((ROOT / "estimator" / "kernels.py").resolve())
    schedule_file = str((ROOT / "estimator" / "schedule.py").resolve())
    assert compiled.load(kernel_dir) is not None

    def load_with(**changes) -> compiled.CompiledKernels | None:
        copy = tmp_path / f"copy{len(list(tmp_path.iterdir()))}"
        shutil.copytree(kernel_dir, copy)
        (copy / compiled.MANIFEST).write_text(json.dumps({**manifest, **changes}))
        return compiled.load(copy)

    edited = load_with(files={**manifest["files"], kernels_file: "0" * 64})
    assert "ridelog.estimator.kernels.normalized_squared_errors" not in edited.kernels
    assert "ridelog.estimator.frame_batch.track_frames" not in edited.kernels  # calls camera_iterated_update
    assert "ridelog.estimator.schedule._schedule" in edited.kernels
    assert load_with(files={**manifest["files"], kernels_file: None, schedule_file: None}).kernels.keys() == \
        {k for k, e in manifest["kernels"].items() if not {kernels_file, schedule_file} & set(e["sources"])}
    assert load_with(files={path: "0" * 64 for path in manifest["files"]}) is None
    assert load_with(environment="0" * 64) is None
    assert compiled.load(tmp_path / "nothing") is None
    copy = tmp_path / "subprocess"
    shutil.copytree(kernel_dir, copy)
    (copy / compiled.MANIFEST).write_text(json.dumps({**manifest, "environment": "0" * 64}))
    code = ("import json, sys\nfrom ridelog.estimator import kernels\n"
            "print(json.dumps([type(kernels.spd_inverse).__name__, 'numba' in sys.modules]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "RIDELOG_KERNELS": str(copy)})
    assert json.loads(out.stdout) == ["CPUDispatcher", True]  # numba's own dispatchers


def test_the_file_digest_covers_every_byte(tmp_path):
    a = tmp_path / "a.py"
    a.write_text("x = 1\n")
    first = compiled.file_digest(str(a))
    a.write_text("x = 2\n")
    assert compiled.file_digest(str(a)) != first
    assert compiled.file_digest(str(tmp_path / "gone.py")) is None


def test_a_module_captured_from_other_runs_or_settings_is_rebuilt(tmp_path, monkeypatch):
    """The manifest records the capture runs and their settings files (`capture_digest`): a module captured
    otherwise, or with no record, is not `captured_as_now`, so `ridelog build-kernels` builds again."""
    from ridelog import compiled_build, paths

    (tmp_path / compiled.MANIFEST).write_text(json.dumps({"captured": compiled_build.capture_digest()}))
    assert compiled_build.captured_as_now(tmp_path)
    settings = tmp_path / "settings"
    shutil.copytree(paths.ESTIMATOR_DIR, settings)
    monkeypatch.setattr(paths, "ESTIMATOR_DIR", settings)
    assert compiled_build.captured_as_now(tmp_path)  # the same bytes
    name = compiled_build.RUNS[0][2]
    (settings / name).write_text((settings / name).read_text() + "# edited\n")
    assert not compiled_build.captured_as_now(tmp_path)
    monkeypatch.setattr(compiled_build, "RUNS", compiled_build.RUNS[:-1])
    (tmp_path / compiled.MANIFEST).write_text(json.dumps({"captured": compiled_build.capture_digest()}))
    assert compiled_build.captured_as_now(tmp_path)
    (tmp_path / compiled.MANIFEST).write_text(json.dumps({"format": 1}))
    assert not compiled_build.captured_as_now(tmp_path)


def test_the_argument_check_accepts_exactly_what_numba_types_as_the_exported_signature():
    """The check (numpy alone) against numba's typeof, a second implementation: a value is accepted iff
    numba types it as the exported type (or its readonly variant where readonly is allowed)."""
    from ridelog.estimator.kernels import CameraArgs, IterationSettings

    rng = np.random.default_rng(0)
    C = rng.normal(size=(3, 4))
    readonly = C.copy()
    readonly.setflags(write=False)
    values = [C, C.T, np.asfortranarray(C), C[:, ::2], C.astype(np.float32), C.astype(">f8"), readonly, C[0], C[None],
              C.tolist(), np.arange(4), np.arange(4, dtype=np.int32), np.zeros(3, np.uint8), np.zeros(3, bool),
              1, 1.0, True, np.int64(1), np.int32(1), np.float64(1.0), np.float32(1.0), np.bool_(True), None, "x",
              CameraArgs(1.0, 2.0, 3.0), CameraArgs(1.0, 2.0, 3), (1.0, 2.0, 3.0),
              IterationSettings(3, 1e-3), IterationSettings(3.0, 1e-3), (1.0, 2.0)]
    exported = [numba.typeof(C), numba.typeof(np.zeros(3, np.uint8)), numba.typeof(np.arange(4)), types.int64, types.float64,
                types.boolean, numba.typeof(CameraArgs(1.0, 2.0, 3.0)), numba.typeof(IterationSettings(3, 1e-3)),
                numba.typeof((1.0, 2.0, 3.0))]
    for t in exported:
        for allow_readonly in (False, True):
            check = compiled.arguments_check([argument_spec([t.copy(readonly=True) if allow_readonly else t]
                                                            if isinstance(t, types.Array) else [t])])
            for value in values:
                try:
                    typed = numba.typeof(value)
                except Exception:  # noqa: BLE001  # numba cannot type it (a non-native byte order)
                    typed = None
                allowed = {t, t.copy(readonly=True)} if isinstance(t, types.Array) and allow_readonly else {t}
                assert check((value,)) == (typed in allowed), (t, allow_readonly, value)
            assert not check(()) and not check((values[0], values[0]))
