"""Modules that are also functions of the API: `ridelog.replay(log)` beside `ridelog.replay.engine`,
`ridelog.studies.montecarlo(...)` beside `ridelog.studies.montecarlo.spawn_seeds`.

A package's sub-module and a function of the same name cannot both be its attribute (importing the
sub-module sets the attribute), so the module itself is made callable (a module's ``__class__`` may be
set to a subclass of ModuleType); the call imports the function on first use.
"""

from __future__ import annotations

import importlib
import sys
from types import ModuleType


class CallableModule(ModuleType):
    """A module whose call is the function named by its ``__call_target__`` ("module:function")."""

    __call_target__: str

    def __call__(self, *args: object, **kwargs: object) -> object:
        module_name, _, function_name = self.__call_target__.partition(":")
        return getattr(importlib.import_module(module_name), function_name)(*args, **kwargs)


def make_callable(module_name: str, target: str) -> ModuleType:
    """Make the (imported) module `module_name` call `target`, "module:function"."""
    module = sys.modules[module_name]
    module.__call_target__ = target
    module.__class__ = CallableModule
    return module
