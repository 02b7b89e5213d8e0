"""Run directories under a log root (:func:`new_run_dir`) and their retention by total size
(:func:`prune_log_root`)."""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path


def new_run_dir(root: str | Path) -> Path:
    """Create and return ``root/<UTC time %Y%m%dT%H%M%SZ>`` (``-1``, ``-2``... appended when
    that name exists), a fresh directory for one run's logs; ``root`` is created if needed."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    n = 0
    while True:
        path = root / (stamp if n == 0 else f"{stamp}-{n}")
        try:
            path.mkdir()
            return path
        except FileExistsError:
            n += 1


def _tree_size_and_mtime(path: Path) -> tuple[int, float]:
    """Total apparent size (bytes) of the files under ``path`` and the newest mtime in it,
    without following symbolic links."""
    st = path.lstat()
    size, newest = 0, st.st_mtime
    for dirpath, dirnames, filenames in os.walk(path, followlinks=False):
        for name in dirnames + filenames:
            try:
                s = os.lstat(os.path.join(dirpath, name))
            except OSError:
                continue
            newest = max(newest, s.st_mtime)
            if name in filenames:
                size += s.st_size
    return size, newest


def prune_log_root(root: str | Path, max_total_bytes: int, keep: str | Path | None = None) -> list[Path]:
    """Delete whole run directories under ``root``, least recently written first (the newest
    mtime of anything in a run), until the files under ``root`` total at most
    ``max_total_bytes``; never ``keep`` (the run being written) nor a directory holding it.
    Files directly in ``root`` count but are not deleted. Returns the directories deleted; one
    that cannot be deleted (permissions) is left and counted."""
    if isinstance(max_total_bytes, bool) or not isinstance(max_total_bytes, int) or max_total_bytes < 0:
        raise ValueError(f"prune_log_root: max_total_bytes must be an int >= 0 (got {max_total_bytes!r})")
    root = Path(root)
    keep_r = Path(keep).resolve() if keep is not None else None
    runs: list[tuple[float, str, Path, int]] = []
    total = 0
    for entry in sorted(root.iterdir()):
        if entry.is_dir() and not entry.is_symlink():
            size, newest = _tree_size_and_mtime(entry)
            total += size
            r = entry.resolve()
            if keep_r is None or not (keep_r == r or r in keep_r.parents):
                runs.append((newest, entry.name, entry, size))
        else:
            try:
                total += entry.lstat().st_size
            except OSError:
                pass
    deleted: list[Path] = []
    for _, _, path, size in sorted(runs):
        if total <= max_total_bytes:
            break
        shutil.rmtree(path, ignore_errors=True)
        if path.exists():
            total -= size - _tree_size_and_mtime(path)[0]  # what went before the error
        else:
            total -= size
            deleted.append(path)
    return deleted
