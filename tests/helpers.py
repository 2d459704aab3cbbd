"""Helpers shared by the test modules, imported there as `from helpers import ...`."""

import contextlib
import csv
import os
import sys

import numpy as np
import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

from tonic_trl.envs.control_suite import RUN_PATH_VARIABLE

TIME_COLUMNS = {"train/seconds", "train/epoch_seconds", "train/steps_per_second"}


def read_log_with_header(path):
    """Return the header and the rows (dicts of strings) of path/log.csv."""
    with open(os.path.join(path, "log.csv"), newline="") as file:
        reader = csv.DictReader(file)
        return reader.fieldnames, list(reader)


def read_log(path):
    """Return the rows (dicts of strings) of path/log.csv."""
    return read_log_with_header(path)[1]


def without_time(rows):
    """Drop the wall-clock columns, which differ between otherwise identical runs."""
    return [{key: value for key, value in row.items() if key not in TIME_COLUMNS} for row in rows]


def assert_same_checkpoints(full, part):
    """Two run folders saved the same checkpoint steps, and their last checkpoints hold the same
    agent, envs and generators (an interrupted and resumed run against an uninterrupted one)."""
    from tonic_trl import checkpoint
    names = [sorted(os.listdir(os.path.join(path, "checkpoints"))) for path in (full, part)]
    assert names[0] == names[1] and names[0], names
    final = [checkpoint.load(os.path.join(path, "checkpoints", names[0][-1])) for path in (full, part)]
    for key in ("agent", "env", "test_env", "rng"):
        assert_same(final[0][key], final[1][key], key)


def assert_same(a, b, where="state"):
    """Assert recursive exact equality of checkpoint contents (tensors, arrays, lists, dicts)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), f"{where}: keys {set(a) ^ set(b)}"
        for key in a:
            assert_same(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), f"{where}: lengths differ"
        for index, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{index}]")
    elif isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and torch.equal(a, b), f"{where}: tensors differ"
    elif isinstance(a, np.ndarray):
        assert np.array_equal(a, b), f"{where}: arrays differ"
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


@contextlib.contextmanager
def in_folder(folder):
    """Runs the body in `folder` (for a module fixture's run, which has no monkeypatch): the CWD
    and RUN_PATH_VARIABLE, which train() sets, are restored afterwards."""
    previous, variable = os.getcwd(), os.environ.get(RUN_PATH_VARIABLE)
    os.chdir(folder)
    try:
        yield
    finally:
        os.chdir(previous)
        if variable is None:
            os.environ.pop(RUN_PATH_VARIABLE, None)
        else:
            os.environ[RUN_PATH_VARIABLE] = variable


@pytest.fixture
def in_tmp_path(tmp_path, monkeypatch):
    """Run in tmp_path, where run folders and dm_control's crashes.txt go."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv(RUN_PATH_VARIABLE, str(tmp_path))
    return tmp_path


@pytest.fixture(autouse=True)
def one_thread():
    """One torch thread: small-tensor updates are dispatch-bound, a second thread on a busy
    2-core machine makes them many times slower, and results must not depend on it."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def closing():
    """Registers envs to close at the end of a test, even when it fails."""
    envs = []
    yield envs.append
    for env in envs:
        if not env.is_closed:
            env.close()


# Ops that make the host wait for the device (their result or output shape is read there).
READING_OPS = {"aten._local_scalar_dense.default", "aten.nonzero.default", "aten.masked_select.default",
               "aten.repeat_interleave.Tensor", "aten._unique2.default", "aten.unique_dim.default",
               "aten.unique_consecutive.default", "aten.equal.default", "aten.is_nonzero.default",
               "aten.allclose.default"}
MASK_INDEXING_OPS = {"aten.index.Tensor", "aten.index_put_.default", "aten.index_put.default"}
COPYING_METHODS = ("tolist", "numpy", "__array__", "cpu")

# The reads that stay, at the update's boundaries (file, function in the stack, ops or None: any).
BOUNDARIES = {
    # TorchRL's GAE splits the segment at its done flags (once per segment, before the iterations).
    "gae": ("torchrl/objectives/value/functional.py", "_fast_vec_gae", None),
    # TorchRL's storage keeps its cursor as a Python int (once per collected batch).
    "cursor": ("torchrl/data/replay_buffers/storages/base.py", "_set_last_cursor", None),
    # TorchRL's writer reads the largest rewritten index (n-step returns, once per batch).
    "write_at": ("torchrl/data/replay_buffers/writers/round_robin.py", "_update_storage_len_for_write_at", None),
    # PPO(stop_on_device=True): how many iterations trained, once per segment after them.
    "ppo_count": ("tonic_trl/agents/ppo.py", "_update_with_stop_on_device", {"aten.nonzero.default"}),
}


def _boundary(frames, what):
    for name, (path, function, ops) in BOUNDARIES.items():
        if (ops is None or what in ops) and any(
                file.endswith(path) and code == function for file, code in frames):
            return name
    return None


class HostReads(TorchDispatchMode):
    """Records every host read made inside the context: `reads` lists (what, where) outside
    the boundaries, `boundary` counts those at each boundary."""

    def __init__(self):
        super().__init__()
        self.reads, self.boundary, self._originals = [], {}, {}

    def _record(self, what):
        frames, frame = [], sys._getframe(2)
        while frame is not None:
            frames.append((frame.f_code.co_filename.replace(os.sep, "/"), frame.f_code.co_name))
            frame = frame.f_back
        name = _boundary(frames, what)
        if name is not None:
            self.boundary[name] = self.boundary.get(name, 0) + 1
            return
        ours = [f"{file.rsplit('/', 1)[-1]}:{code}" for file, code in frames
                if "/tonic_trl/" in file or "/tests/" in file]
        self.reads.append((what, " <- ".join(ours[:4])))

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        name = str(func)
        if name in READING_OPS or (name in MASK_INDEXING_OPS and any(
                isinstance(index, torch.Tensor) and index.dtype in (torch.bool, torch.uint8)
                for index in (args[1] if len(args) > 1 and isinstance(args[1], (list, tuple)) else ()))):
            self._record(name)
        return func(*args, **(kwargs or {}))

    def __enter__(self):
        for name in COPYING_METHODS:
            original = self._originals[name] = getattr(torch.Tensor, name)

            def patched(tensor, *arguments, _original=original, _name=name, **keywords):
                self._record(f"Tensor.{_name}")
                return _original(tensor, *arguments, **keywords)
            setattr(torch.Tensor, name, patched)
        return super().__enter__()

    def __exit__(self, *exception):
        for name, original in self._originals.items():
            setattr(torch.Tensor, name, original)
        return super().__exit__(*exception)
