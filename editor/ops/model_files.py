"""The model files a restoration loads, named by SHA-256, so a worker elsewhere (another
process, a Ray node) checks it loads what the grow's owner chose (no Qt here).

The owner lists them once (`models_for`); a worker checks each before its first spawn
(`verified`): the file at the same path with that digest, else — a node that does not have
the path — the bytes from the cluster's object store (`ModelFile.blob`, a callable giving
them), written to a cache folder named by the digest and checked in turn.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

from ..base.errors import RestoreError
from ..restoration.restore import RestoreSettings, resolve_backend


class ModelMismatch(RestoreError):
    """A worker's model file is not the one the grow was started with."""


@dataclass(frozen=True)
class ModelFile:
    path: str                        # as the owner resolved it (absolute)
    sha256: str
    root: str | None = None          # the model folder it belongs to (diffusion), if any
    blob: Callable[[], bytes] | None = None   # the bytes, from the cluster's object store


def digest(path: Path) -> str:
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


def model_path(settings: RestoreSettings) -> Path | None:
    """The file (learned) or folder (diffusion) the settings' backend loads; None for a
    backend with no model."""
    from ..restoration.model_store import resolve
    backend = resolve_backend(settings.backend)
    if backend == "learned":
        from .. import restore_onnx
        return resolve(settings.model, ("inpaint", "restore")) or restore_onnx.SHIPPED_MODEL
    if backend == "diffusion":
        from ..restoration import diffusion
        return resolve(settings.model, "diffusion") if settings.model else \
            diffusion.configured_model()
    return None


def models_for(settings: RestoreSettings) -> tuple[ModelFile, ...]:
    """Every file the settings' backend loads, with its digest (read once here)."""
    path = model_path(settings)
    if path is None or not path.exists():
        return ()   # the backend says what is missing when it runs
    path = path.resolve()
    if path.is_file():
        return (ModelFile(str(path), digest(path)),)
    return tuple(ModelFile(str(f), digest(f), str(path))
                 for f in sorted(path.rglob("*")) if f.is_file())


_checked: dict[tuple[str, str], str] = {}   # (path, digest) → the path that has it, per process


def verified(models: tuple[ModelFile, ...], settings: RestoreSettings) -> RestoreSettings:
    """The settings a worker runs with: the same, when each model file is at its path with
    its digest; pointing at a cached copy from the object store where the path is missing
    here. ModelMismatch when a file differs and no copy can be had."""
    moved: str | None = None
    for m in models:
        key = (m.path, m.sha256)
        if key not in _checked:
            _checked[key] = _located(m)
        if _checked[key] != m.path:   # a copy: the file itself, or the folder it is in
            moved = _checked[key] if m.root is None else str(_cache() / digest_of_root(m))
    return settings if moved is None else replace(settings, model=moved)


def _located(m: ModelFile) -> str:
    here = Path(m.path)
    if here.is_file() and digest(here) == m.sha256:
        return m.path
    if m.blob is None:
        found = digest(here) if here.is_file() else "no such file"
        raise ModelMismatch(f"{m.path}: not the model the grow started with (SHA-256 "
                            f"{m.sha256[:12]}…, here {found[:12]})")
    relative = Path(m.path).relative_to(m.root) if m.root else Path(here.name)
    root = m.sha256 if m.root is None else digest_of_root(m)
    cached = _cache() / root / relative
    if not (cached.is_file() and digest(cached) == m.sha256):
        cached.parent.mkdir(parents=True, exist_ok=True)
        partial = cached.with_name(cached.name + f".{os.getpid()}.part")
        partial.write_bytes(m.blob())
        if digest(partial) != m.sha256:
            partial.unlink()
            raise ModelMismatch(f"{m.path}: the copy from the cluster is not the model the "
                                "grow started with")
        partial.replace(cached)
    return str(cached)


def digest_of_root(m: ModelFile) -> str:
    """A folder's cache name: its own path's digest (its files are checked one by one)."""
    return hashlib.sha256(str(m.root).encode()).hexdigest()


def _cache() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    try:
        folder = Path(base) / "unroll" / "models-by-sha256"
        folder.mkdir(parents=True, exist_ok=True)
        return folder
    except OSError:
        return Path(tempfile.gettempdir()) / "unroll-models-by-sha256"
