"""Atomic file writes: a crash mid-write never leaves a half-written file behind."""

import io
import os
import tempfile

import torch

TEMPORARY_PREFIX = ".tmp-"  # a file named so is a write in progress, or one killed midway


def atomic_write_bytes(path, data: bytes):
    """Writes `data` to a temporary file in the same folder, then renames it over `path`."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=folder, prefix=TEMPORARY_PREFIX, suffix="-" + os.path.basename(path))
    try:
        with os.fdopen(handle, "wb") as file:
            file.write(data)
            file.flush()
            os.fsync(file.fileno())
        os.replace(temporary, path)
        _sync_folder(folder)
    except BaseException:
        if os.path.exists(temporary):
            os.remove(temporary)
        raise


def _sync_folder(folder):
    """Makes the rename itself durable (a power loss right after it could undo it otherwise)."""
    try:
        handle = os.open(folder, os.O_RDONLY)
    except OSError:  # not possible on every platform / file system
        return
    try:
        os.fsync(handle)
    except OSError:
        pass
    finally:
        os.close(handle)


def atomic_write_text(path, text: str):
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_torch_save(obj, path):
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    atomic_write_bytes(path, buffer.getvalue())
