"""OpenBLAS's kernels pinned before numpy loads (`ridelog.blas`), so results are the same bit for bit on every
x86-64 CPU with AVX2: the tests' fixed digests hold on any such machine."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from ridelog.blas import CORETYPE, cpu_flags, pin_kernels

PINNABLE = {"avx2", "fma"} <= cpu_flags()


def _probe(code: str, **env: str) -> str:
    """Run `code` in a fresh interpreter without OPENBLAS_CORETYPE (unless given) and return its output."""
    environ = {k: v for k, v in os.environ.items() if k != "OPENBLAS_CORETYPE"} | env
    return subprocess.run([sys.executable, "-c", code], env=environ, capture_output=True, text=True, check=True).stdout.strip()


LOADED = ("import os, numpy, threadpoolctl; "
          "print(os.environ.get('OPENBLAS_CORETYPE'), sorted({i['architecture'] for i in threadpoolctl.threadpool_info()}))")


@pytest.mark.skipif(not PINNABLE, reason="the CPU has no AVX2/FMA: nothing is pinned")
def test_import_ridelog_pins_the_haswell_kernels_for_numpy():
    out = _probe("import ridelog; " + LOADED)
    assert out == f"{CORETYPE} ['{CORETYPE}']"


@pytest.mark.skipif(not PINNABLE, reason="the CPU has no AVX2/FMA: nothing is pinned")
def test_the_users_core_type_is_kept_and_numpy_first_is_left_alone():
    assert _probe("import ridelog; " + LOADED, OPENBLAS_CORETYPE="Sandybridge") == "Sandybridge ['Sandybridge']"
    assert _probe("import numpy, ridelog, os; print(os.environ.get('OPENBLAS_CORETYPE'))") == "None"


def test_this_session_runs_on_the_pinned_kernels():
    """The digests asserted elsewhere were taken with the pinned kernels: numpy came after ridelog here."""
    threadpoolctl = pytest.importorskip("threadpoolctl")
    if not PINNABLE:
        pytest.skip("the CPU has no AVX2/FMA")
    assert pin_kernels() == os.environ.get("OPENBLAS_CORETYPE")
    assert {i["architecture"] for i in threadpoolctl.threadpool_info() if i["internal_api"] == "openblas"} == {CORETYPE}


def test_cpu_flags_of_an_unreadable_file_are_empty(tmp_path):
    assert cpu_flags(str(tmp_path / "missing")) == set()
    (tmp_path / "cpuinfo").write_text("processor : 0\nflags : fpu avx2 fma sse2\n")
    assert cpu_flags(str(tmp_path / "cpuinfo")) == {"fpu", "avx2", "fma", "sse2"}
