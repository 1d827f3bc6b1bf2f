"""Where a run starts (``api.build``, the CLI): the persistent XLA compilation cache.

A compiled program (the jitted chunk, the neighbour build, ...) is written to a directory and
read back by the next process that compiles the same program, so a second run of a scene skips
XLA compilation (docs/performance.md).  The directory is, in this order: the setting
``runtime.compilation_cache`` (a directory, or false to disable), the environment variable
``MPSJAX_CACHE_DIR`` (empty, 0, false, off: disabled), else ``$XDG_CACHE_HOME/mpsjax/xla``
(``~/.cache/mpsjax/xla``).  A cache directory the user gave jax itself is kept when neither the
setting nor the variable says otherwise.  Nothing here runs at import.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Optional

import jax
from jax.experimental.compilation_cache import compilation_cache as _jax_cache

ENV = "MPSJAX_CACHE_DIR"
_OFF = ("", "0", "false", "off", "no")


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/mpsjax/xla``, XDG_CACHE_HOME defaulting to ``~/.cache``."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "mpsjax" / "xla"


def cache_dir(setting=None) -> Optional[Path]:
    """The cache directory a run uses, or None (disabled): ``setting`` (the value of
    runtime.compilation_cache: None = not set, False = off, else a directory), then
    $MPSJAX_CACHE_DIR, then ``default_cache_dir()``."""
    if setting is False:
        return None
    if setting is not None:
        return Path(str(setting)).expanduser()
    env = os.environ.get(ENV)
    if env is not None:
        return None if env.strip().lower() in _OFF else Path(env).expanduser()
    return default_cache_dir()


def use_compilation_cache(setting=None) -> Optional[Path]:
    """Point jax's persistent compilation cache at ``cache_dir(setting)`` (or turn it off) and
    cache every program whatever its compile time (CPU programs compile in well under jax's
    default 1 s threshold); returns the directory in use (None: off)."""
    own = jax.config.jax_compilation_cache_dir
    path = cache_dir(setting)
    if setting is None and os.environ.get(ENV) is None and own:
        path = Path(own)                         # the user's own jax cache
    want = None if path is None else str(path)
    changed = (want != own) or (jax.config.jax_enable_compilation_cache != (want is not None))
    if want is None:
        jax.config.update("jax_enable_compilation_cache", False)
    else:
        path.mkdir(parents=True, exist_ok=True)
        jax.config.update("jax_enable_compilation_cache", True)
        jax.config.update("jax_compilation_cache_dir", want)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    if changed:
        _jax_cache.reset_cache()                 # jax opens its cache once: reopen it
    return path
