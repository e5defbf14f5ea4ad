"""The garbage collector during a command's start-up.

Importing numpy, numba, scipy and pandas creates some hundreds of thousands of objects that live as long
as the process; each run of the cyclic garbage collector while they pile up goes through them again, a
quarter of a second of a short replay's start-up. The command line pauses the collector from the start
(`pause`); the work calls `resume` once its imports are done, which moves every object made so far out of
the collector's sight (``gc.freeze``) and turns it back on, so the work itself is collected as usual.
Used as a library, nothing is paused and `resume` does nothing.

A kernel's first matrix product, through numba's JIT or the ahead-of-time compiled module
(ridelog.compiled), imports ``scipy.linalg.cython_blas`` (the BLAS numba's ``np.dot`` calls);
importing it runs all of ``scipy.linalg``'s package (0.2 s, numpy.f2py and numpy.testing among it) for
one extension module. `preload_blas` loads that module alone.
"""

from __future__ import annotations

import gc
import sys

_paused = False


def pause() -> None:
    """Turn the collector off until `resume` (the command line, before anything is imported)."""
    global _paused
    if gc.isenabled():
        gc.disable()
        _paused = True


def resume() -> None:
    """If `pause` turned the collector off: freeze what exists now and turn it back on."""
    global _paused
    if _paused:
        _paused = False
        gc.freeze()
        gc.enable()


def preload_blas() -> None:
    """Put scipy's ``cython_blas`` extension in ``sys.modules`` without running ``scipy.linalg``'s
    ``__init__`` (the kernels ask for the module by its full name; a later ``import scipy.linalg`` imports the
    package as usual). Does nothing if the module is there already, or cannot be found or loaded."""
    name = "scipy.linalg.cython_blas"
    if name in sys.modules or "scipy.linalg" in sys.modules:
        return
    try:
        import importlib.machinery
        import importlib.util

        import scipy

        spec = importlib.machinery.PathFinder.find_spec("cython_blas", [f"{scipy.__path__[0]}/linalg"])
        if spec is None:
            return
        spec.name = name
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    except (ImportError, OSError):
        return
    sys.modules[name] = module
