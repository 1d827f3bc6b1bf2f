"""Output directories: what a command may write where (issue 17).

A command (``run``, ``sweep``, ``calibrate``) writes only into a directory that is new, empty,
or holds the marker ``.mpsjax-run.json`` of an earlier run of the same kind and config.  The
marker records every file the command wrote (size, modification time, sha256): only those
files, unchanged since, count as the command's own (a copied directory keeps its content).  A file that is not its own -- the user's
notes under ``particles/``, a config.yaml edited since, the input config itself -- is never
overwritten or deleted; if it sits where the command would write, the command stops with a
one-line ``ConfigError`` before anything is built or compiled.  Existing files, system
directories (/proc, /sys, /dev) and places that cannot be written are refused the same way.
"""
from __future__ import annotations

import fnmatch
import hashlib
import json
import os
import shutil
from pathlib import Path

from .errors import ConfigError

MARKER = ".mpsjax-run.json"
FORMAT = 1
SYSTEM_DIRS = ("/proc", "/sys", "/dev")


def digest(obj) -> str:
    """A short sha256 of a JSON-able object (keys sorted): the fingerprint of a config."""
    text = json.dumps(obj, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def flat(cfg: dict, prefix="") -> dict:
    """{dotted key: value} of a nested settings dict."""
    out = {}
    for k, v in cfg.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(flat(v, key + "."))
        else:
            out[key] = v
    return out


def differing(a: dict, b: dict, limit=4) -> str:
    """'key (old -> new), ...' of the dotted keys in which two settings dicts differ."""
    fa, fb = flat(a), flat(b)
    first = ("scene", "precision", "scheme")      # what a user recognises first
    keys = sorted((k for k in set(fa) | set(fb) if fa.get(k, "<unset>") != fb.get(k, "<unset>")),
                  key=lambda k: (k not in first, k))
    text = ", ".join(f"{k} ({fa.get(k, '<unset>')!r} -> {fb.get(k, '<unset>')!r})"
                     for k in keys[:limit])
    return text + (f" and {len(keys) - limit} more" if len(keys) > limit else "")


def _stamp(path: Path):
    """[size, mtime_ns, sha256] of a file: what says it is unchanged since it was written."""
    st = path.stat()
    return [st.st_size, st.st_mtime_ns, _sha256(path)]


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _unchanged(path: Path, stamp) -> bool:
    """Same size and modification time, or (a copied directory: new times) the same content."""
    st = path.stat()
    return st.st_size == stamp[0] and (st.st_mtime_ns == stamp[1] or [_sha256(path)] == stamp[2:])


def _write_json(path: Path, obj):
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "w") as f:
            json.dump(obj, f, indent=1, default=repr)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


class OutDir:
    """A claimed output directory (``claim``); ``record`` the files written into it."""

    def __init__(self, path: Path, option: str, marker: dict):
        self.path, self.option, self.marker = path, option, marker

    @property
    def files(self) -> dict:
        return self.marker["files"]

    def own(self, rel: str) -> bool:
        """True if ``rel`` was written by this kind of command here and is unchanged since."""
        if any(rel.startswith(d + "/") for d in self.marker["dirs"]):
            return True
        p = self.path / rel
        return rel in self.files and p.is_file() and _unchanged(p, self.files[rel])

    def foreign(self, patterns) -> list:
        """The existing files matching ``patterns`` (relative globs) that are not our own."""
        hits = []
        for f in sorted(self.path.rglob("*")):
            rel = f.relative_to(self.path).as_posix()
            if (f.is_file() or f.is_symlink()) and rel != MARKER and not self.own(rel) \
                    and any(fnmatch.fnmatch(rel, p) for p in patterns):
                hits.append(rel)
        return hits

    def refuse(self, rel: str, why: str):
        raise ConfigError(f"{self.option} {self.path}: {rel} {why}; it is left alone (move it, "
                          f"or give another {self.option})")

    def record(self, *rels: str):
        """Record files just written (by this command) as our own."""
        for rel in rels:
            p = self.path / rel
            if p.is_file():
                self.files[rel] = _stamp(p)
        self.save()

    def owned_dir(self, rel: str) -> Path:
        """A directory whose contents a library writes (orbax checkpoints), owned as a whole."""
        if rel not in self.marker["dirs"]:
            self.marker["dirs"].append(rel)
            self.save()
        return self.path / rel

    def clear(self):
        """Delete our own files and owned directories (a fresh run over an earlier one of the same
        config); files that are not our own stay (and are no longer recorded)."""
        for rel in list(self.files):
            if self.own(rel):
                (self.path / rel).unlink()
            del self.files[rel]
        for rel in self.marker["dirs"]:
            d = self.path / rel
            if d.is_dir():
                shutil.rmtree(d)
        self.marker["dirs"] = []
        self.save()

    def update(self, settings: dict):
        """The directory now holds a run of ``settings`` (a resume with an edited config)."""
        self.marker.update(fingerprint=digest(settings), settings=settings)
        self.save()

    def save(self):
        try:
            _write_json(self.path / MARKER, self.marker)
        except OSError as e:
            raise ConfigError(f"{self.option} {self.path}: cannot write there ({e.strerror})") from None


def _check_place(path: Path, option: str):
    """Refuse system directories and existing non-directories; create the directory."""
    real = os.path.realpath(path)
    for s in SYSTEM_DIRS:
        if real == s or real.startswith(s + "/"):
            raise ConfigError(f"{option} {path}: is under the system directory {s}; give a "
                              "directory of your own")
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{option} {path}: is an existing file, not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"{option} {path}: cannot create the directory ({e.strerror})") from None


def _read_marker(path: Path, option: str):
    m = path / MARKER
    try:
        marker = json.loads(m.read_text())
        if not isinstance(marker, dict) or not {"kind", "fingerprint", "files", "dirs"} <= set(marker):
            raise ValueError
    except (OSError, ValueError):
        raise ConfigError(f"{option} {path}: {MARKER} is unreadable (not written by this mpsjax); "
                          f"give another {option}") from None
    return marker


def claim(path, kind: str, settings: dict, *, writes=("*",), inputs=(), option="--out",
          resume=False, fresh=False) -> OutDir:
    """Claim ``path`` for a command of ``kind`` with the resolved ``settings``, before anything
    is built: the directory must be new, empty or hold the marker of a ``kind`` of the same
    settings (``resume``: any settings; ``fresh``: any settings, own files cleared by the
    caller); no file matching ``writes`` (relative globs) that is not our own may be there, and
    no ``inputs`` file may be one we would write.  Returns the ``OutDir``; writes the marker."""
    path = Path(path)
    _check_place(path, option)
    entries = [e.name for e in path.iterdir()]
    if entries and MARKER not in entries:
        raise ConfigError(f"{option} {path}: is not empty and is not an mpsjax output directory "
                          f"(it holds {sorted(entries)[0]!r}); give a new or empty directory")
    fp = digest(settings)
    marker = _read_marker(path, option) if entries else {
        "format": FORMAT, "kind": kind, "fingerprint": fp, "settings": settings, "files": {},
        "dirs": []}
    if marker["kind"] != kind:
        raise ConfigError(f"{option} {path}: holds the output of mpsjax {marker['kind']}, not of "
                          f"{kind}; give another {option}")
    od = OutDir(path, option, marker)
    for f in inputs:
        f = Path(f)
        for rel in set(od.files) | {"config.yaml"}:
            if f.is_file() and (path / rel).exists() and os.path.samefile(f, path / rel):
                od.refuse(rel, "is the input config, which is never overwritten")
    if marker["fingerprint"] != fp and not (resume or fresh):
        noun = {"calibrate": "calibration"}.get(kind, kind)
        raise ConfigError(f"{option} {path}: holds the output of a different {noun} config (it "
                          f"differs in {differing(marker.get('settings', {}), settings)}); give "
                          f"another {option}")
    for rel in od.foreign(writes):
        od.refuse(rel, "is not a file mpsjax wrote (added or changed since)")
    od.save()
    return od
