"""Output paths, checked before any simulation: one-line errors that name the option."""

from __future__ import annotations

import os
from pathlib import Path

from quadfl.errors import QuadflError

__all__ = ["check_output_dir", "check_output_file", "cache_folders", "user_cache_folder"]


def check_output_dir(out_dir: str | Path, option: str = "--out") -> Path:
    """Create ``out_dir`` (and parents) or raise a one-line :class:`QuadflError` naming ``option``."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise QuadflError(f"{option}: {str(out)!r} exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise QuadflError(f"{option}: cannot create {str(out)!r}: {exc.strerror or exc}") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise QuadflError(f"{option}: cannot write into {str(out)!r} (no write permission)")
    return out


def check_output_file(path: str | Path | None, option: str) -> None:
    """Fail if the file ``path`` cannot be written (creates missing parent folders); None: no-op."""
    if not path:
        return
    p = Path(path)
    if p.is_dir():
        raise QuadflError(f"{option}: {str(path)!r} is a directory")
    parent = p.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise QuadflError(
            f"{option}: cannot write {str(path)!r} (cannot create {str(parent)!r}: {exc.strerror})"
        ) from None
    if not os.access(parent, os.W_OK):
        raise QuadflError(f"{option}: cannot write {str(path)!r} (no write permission in {str(parent)!r})")


def user_cache_folder() -> Path:
    """quadfl's per-user cache: ``$XDG_CACHE_HOME/quadfl``, by default ``~/.cache/quadfl``."""
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "quadfl"


def cache_folders(package_folder: Path) -> list[Path]:
    """Where a derived artefact of the code in ``package_folder`` (compiled kernels, derived references)
    is kept, in order: that folder's ``__pycache__`` (beside Python's own), else the per-user cache
    (:func:`user_cache_folder`, for read-only installs). The one home of the cache locations."""
    return [Path(package_folder) / "__pycache__", user_cache_folder()]
