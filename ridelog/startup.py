"""The garbage collector during a command's start-up.

Importing numpy, numba, scipy and pandas creates some hundreds of thousands of objects that live as long
as the process; each run of the cyclic garbage collector while they pile up goes through them again, a
quarter of a second of a short replay's start-up. The command line pauses the collector from the start
(`pause`); the work calls `resume` once its imports are done, which moves every object made so far out of
the collector's sight (``gc.freeze``) and turns it back on, so the work itself is collected as usual.
Used as a library, nothing is paused and `resume` does nothing.
"""

from __future__ import annotations

import gc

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
