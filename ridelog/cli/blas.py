"""The same results on every x86-64 machine: OpenBLAS's kernels pinned before numpy loads, in the processes
ridelog owns (the `ridelog` command, the test suite's configuration), never on import of the library.

numpy and scipy ship OpenBLAS built for many CPUs and pick the kernels at load time: on a CPU with
AVX-512 the SkylakeX kernels, on other AVX2 CPUs (and AMD's Zen) the Haswell ones. Their sums are
rounded differently, so the same log replayed on two machines gave results that differ in the last
bits (and different digests). `pin_kernels` sets ``OPENBLAS_CORETYPE=Haswell`` where the CPU has
AVX2 and FMA, which every such CPU runs; it leaves a value the user set, and does nothing once numpy
is loaded (OpenBLAS reads the variable when it loads) or on another architecture (docs/install.md,
"Bit for bit across machines"). The variable is inherited by the processes the command starts (a study's
workers). A program that uses ridelog as a library and wants the same digests sets the variable itself.
"""

from __future__ import annotations

import os
import platform
import sys

#: The OpenBLAS kernels ridelog pins on x86-64 CPUs with AVX2 and FMA.
CORETYPE = "Haswell"


def cpu_flags(path: str = "/proc/cpuinfo") -> set[str]:
    """The first CPU's feature flags (Linux), empty where they cannot be read."""
    try:
        with open(path, encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.partition(":")[2].split())
    except OSError:
        pass
    return set()


def pin_kernels() -> str | None:
    """Set OPENBLAS_CORETYPE to `CORETYPE` if it is unset, numpy is not loaded yet, and the CPU is x86-64
    with AVX2 and FMA; the core type in force (the user's, or the pinned one), or None."""
    if "OPENBLAS_CORETYPE" in os.environ:
        return os.environ["OPENBLAS_CORETYPE"]
    if "numpy" in sys.modules or platform.machine().lower() not in ("x86_64", "amd64"):
        return None
    if {"avx2", "fma"} <= cpu_flags():
        os.environ["OPENBLAS_CORETYPE"] = CORETYPE
        return CORETYPE
    return None
