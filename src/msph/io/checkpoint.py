"""Checkpoints: the full state of a run, written atomically with a checksum.

File layout (``RUN_DIR/checkpoints/step-<k>.ckpt``)::

    MSPH-CHECKPOINT 1\\n
    {"sha256": ..., "bytes": N, "step": k, "time": t, ...}\\n     (one JSON line)
    <N bytes: numpy .npz archive of the state arrays>

Written to a temporary file in the same directory, fsync'ed, then renamed over the final
name (and the directory fsync'ed), so a checkpoint either exists whole or not at all. A file
whose checksum, length or archive does not verify is refused with a reason, and
:func:`load_latest` falls back to the previous one.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import warnings
from pathlib import Path

import numpy as np

MAGIC = b"MSPH-CHECKPOINT 1\n"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used (the message says why)."""


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory fds
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write(directory: Path, step: int, arrays: dict[str, np.ndarray], meta: dict, keep: int = 2) -> Path:
    """Write ``arrays`` (+ ``meta``, JSON-able) as the checkpoint of ``step``; keep the newest
    ``keep`` checkpoints. Returns the path."""
    directory.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    payload = buf.getvalue()
    head = dict(meta, sha256=hashlib.sha256(payload).hexdigest(), bytes=len(payload), step=step)
    final = directory / f"step-{step:010d}.ckpt"
    tmp = directory / f".{final.name}.tmp"
    with open(tmp, "wb") as f:
        f.write(MAGIC)
        f.write(json.dumps(head).encode() + b"\n")
        f.write(payload)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, final)
    _fsync_dir(directory)
    for old in list_checkpoints(directory)[keep:]:
        old.unlink(missing_ok=True)
    return final


def list_checkpoints(directory: Path) -> list[Path]:
    """Checkpoint files of ``directory``, newest (highest step) first."""
    if not directory.is_dir():
        return []
    return sorted(directory.glob("step-*.ckpt"), reverse=True)


def read(path: Path) -> tuple[dict, dict[str, np.ndarray]]:
    """(meta, arrays) of a checkpoint, verified; raises CheckpointError with the reason."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot be read ({exc.strerror})") from None
    if not data.startswith(MAGIC):
        raise CheckpointError(f"{path}: not an msph checkpoint (bad header)")
    nl = data.find(b"\n", len(MAGIC))
    if nl < 0:
        raise CheckpointError(f"{path}: truncated (incomplete header, {len(data)} bytes)")
    try:
        meta = json.loads(data[len(MAGIC): nl])
        size, digest = int(meta["bytes"]), str(meta["sha256"])
    except (ValueError, KeyError, TypeError):
        raise CheckpointError(f"{path}: damaged header") from None
    payload = data[nl + 1:]
    if len(payload) != size:
        raise CheckpointError(f"{path}: truncated ({len(payload)} of {size} bytes)")
    if hashlib.sha256(payload).hexdigest() != digest:
        raise CheckpointError(f"{path}: checksum mismatch (the file is corrupted)")
    try:
        with np.load(io.BytesIO(payload), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as exc:  # a verified payload that numpy cannot read: still refuse cleanly
        raise CheckpointError(f"{path}: unreadable archive ({exc})") from None
    return meta, arrays


def load_latest(directory: Path) -> tuple[Path, dict, dict[str, np.ndarray]]:
    """The newest checkpoint of ``directory`` that verifies; warns about each one skipped."""
    found = list_checkpoints(directory)
    if not found:
        raise CheckpointError(f"{directory}: no checkpoint to restart from")
    reasons = []
    for path in found:
        try:
            meta, arrays = read(path)
        except CheckpointError as exc:
            reasons.append(str(exc))
            warnings.warn(f"skipping checkpoint: {exc}; trying the previous one", stacklevel=2)
            continue
        return path, meta, arrays
    raise CheckpointError("no usable checkpoint: " + "; ".join(reasons))
