"""Third-party modules imported on first use, so that a command pays only for what it runs
(``import mpsjax`` does not import jax-cfd or scipy's integrators; docs/performance.md).

``module(name, on_load)`` returns a stand-in whose first attribute access imports ``name``
(and calls ``on_load()`` once, e.g. jax-cfd's shims); afterwards it forwards every attribute.
Only for third-party modules: mpsjax's own modules are imported at module level (layering)."""
from __future__ import annotations

import importlib
import types


class LazyModule(types.ModuleType):
    """A module imported on its first attribute access."""

    def __init__(self, name, on_load=None):
        super().__init__(name)
        self.__dict__["_lazy"] = (name, on_load, [])

    def _load(self):
        name, on_load, cell = self.__dict__["_lazy"]
        if not cell:
            mod = importlib.import_module(name)
            if on_load is not None:
                on_load()
            cell.append(mod)
        return cell[0]

    def __getattr__(self, attr):
        return getattr(self._load(), attr)

    def __dir__(self):
        return dir(self._load())


def module(name, on_load=None) -> LazyModule:
    """``name`` imported when first used (``on_load()`` then runs once, after the import)."""
    return LazyModule(name, on_load)
