"""The learning scripts' one-run helper: one thread, its output kept, finished runs skipped."""

import os
import subprocess
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir, "benchmark"))
import train_runs  # noqa: E402

WRITE_THREADS = "import os; open('ran', 'w').write(os.environ['OMP_NUM_THREADS'] + os.environ['MKL_NUM_THREADS'])"


def test_a_run_gets_one_thread_and_its_output_is_kept(tmp_path):
    command = [sys.executable, "-c", WRITE_THREADS + "; print('hello')"]
    train_runs.train(str(tmp_path), str(tmp_path / "run"), command, "run.out")
    assert (tmp_path / "ran").read_text() == "11"
    assert (tmp_path / "run.out").read_text() == "hello\n"


def test_a_run_with_checkpoints_is_skipped(tmp_path):
    os.makedirs(tmp_path / "run" / "checkpoints")
    train_runs.train(str(tmp_path), str(tmp_path / "run"), [sys.executable, "-c", WRITE_THREADS], "run.out")
    assert not (tmp_path / "ran").exists()


def test_a_failed_run_raises(tmp_path):
    with pytest.raises(subprocess.CalledProcessError):
        train_runs.train(str(tmp_path), str(tmp_path / "run"), [sys.executable, "-c", "raise SystemExit(3)"], "run.out")
