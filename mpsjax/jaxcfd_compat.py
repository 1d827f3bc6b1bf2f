"""Make jax-cfd 0.2.1 run on current jax (>= 0.6) without editing site-packages and without
touching the ``jax`` module itself.

Two incompatibilities (measured, docs/dependencies.md):
  * jax-cfd calls ``jax.tree_map``, ``jax.tree_leaves``, ``jax.tree_flatten``, ... which jax
    removed.  Each imported ``jax_cfd`` module gets, as its global ``jax``, a proxy of the
    ``jax`` module that adds those names (as the ``jax.tree_util`` functions) and forwards
    everything else; ``jax`` as the user imports it is unchanged.
  * ``ConstantBoundaryConditions._pad`` passes ``bc_values`` with ``None`` entries (periodic
    axes of a mixed periodic/wall box) to ``jnp.pad(..., constant_values=...)``, which current
    jax rejects; we wrap it (on jax-cfd's class) so ``None`` becomes 0 (the value is never used
    on a periodic axis, which is padded with ``mode='wrap'``).

``install()`` is idempotent; importing ``mpsjax.gas`` calls it right after importing jax-cfd.
"""
from __future__ import annotations

import copy
import functools
import sys
import types

import jax

_TREE = ("tree_map", "tree_leaves", "tree_flatten", "tree_unflatten", "tree_structure",
         "tree_transpose", "tree_reduce", "tree_all")


class _JaxWithTreeAliases(types.ModuleType):
    """``jax`` as jax-cfd expects it: the removed ``jax.tree_*`` aliases, the rest forwarded."""

    def __getattr__(self, name):
        if name in _TREE:
            return getattr(jax.tree_util, name)
        return getattr(jax, name)


JAX = _JaxWithTreeAliases("jax")
_installed = False


def _none_to_zero(values):
    if values is None:
        return 0.0
    if isinstance(values, (tuple, list)):
        return tuple(_none_to_zero(v) for v in values)
    return values


def install() -> None:
    """Point the imported jax-cfd modules' ``jax`` at the proxy and wrap jax-cfd's ``_pad``
    (once)."""
    global _installed
    if _installed:
        return
    from jax_cfd.base import boundaries

    for name, mod in list(sys.modules.items()):
        if name.startswith("jax_cfd") and getattr(mod, "jax", None) is jax:
            mod.jax = JAX
    cls = boundaries.ConstantBoundaryConditions
    original = cls._pad

    @functools.wraps(original)
    def _pad(self, u, width, axis, mode=boundaries.Padding.EXTEND):
        fixed = copy.copy(self)
        object.__setattr__(fixed, "bc_values", _none_to_zero(self.bc_values))
        return original(fixed, u, width, axis, mode=mode)

    _pad.__wrapped_by_mpsjax__ = True
    cls._pad = _pad
    _installed = True
