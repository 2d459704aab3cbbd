"""Helpers shared by the test modules, imported there as `from helpers import ...`."""

import csv
import os

import numpy as np
import pytest
import torch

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
