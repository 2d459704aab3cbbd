"""Tests of tonic_trl.threads: the default rule's table, bad --threads values, the usable
cores (affinity and cgroup quotas), the sharing warning, and `--threads` end to end: the
trainer process and every --parallel worker, kept on resume."""

import glob
import os
import re
import subprocess
import sys

import pytest
import torch
import yaml

from tonic_trl import threads
from tonic_trl.play import main as play_main
from tonic_trl.train import main as train_main

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PENDULUM = "tonic_trl.envs.Gym('Pendulum-v1')"
RANDOM = "tonic_trl.agents.UniformRandom()"


@pytest.fixture(autouse=True)
def torch_threads():
    """Training in this process sets its torch threads: put them back."""
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


# (usable cores, env worker processes, device) -> the trainer's default torch threads.
DEFAULT_TABLE = [
    (1, 1, "cpu", 1), (2, 1, "cpu", 1), (2, 4, "cpu", 1), (3, 2, "cpu", 1), (16, 1, "cpu", 1), (64, 8, "cpu", 1),
    (1, 1, "cuda", 1), (16, 1, "cuda", 1), (16, 8, "cuda:0", 1), (16, 1, "mps", 1),
]


@pytest.mark.parametrize("cores, workers, device, expected", DEFAULT_TABLE)
def test_the_default_rule_table(cores, workers, device, expected):
    assert threads.default_threads(cores, workers, device) == expected
    assert threads.choose(None, cores, workers, device) == (expected, None)
    assert threads.choose(1, cores, workers, device) == (1, None)  # a request wins over the rule
    assert threads.choose(cores, cores, workers, device) == (cores, None)


@pytest.mark.parametrize("cores, workers, expected", [(1, 1, 1), (2, 1, 2), (2, 2, 1), (2, 4, 1), (16, 4, 4),
                                                      (16, 3, 5)])
def test_runs_at_once_count_the_env_workers(cores, workers, expected):
    assert threads.default_runs(cores, workers) == expected


def test_a_request_is_kept_to_the_usable_cores():
    assert threads.choose(2, 2, 1, "cpu") == (2, None)
    assert threads.choose("1", 16, 1, "cpu") == (1, None)
    count, warning = threads.choose(8, 2, 1, "cpu")
    assert count == 2
    assert warning == ("--threads 8 is more than the 2 core(s) this process may use (its CPU affinity and "
                       "cgroup quota): using 2 thread(s)")


@pytest.mark.parametrize("value, message", [
    (0, "--threads 0: a run needs at least 1 thread"), (-1, "--threads -1: a run needs at least 1 thread"),
    ("abc", "--threads 'abc': give a whole number of threads, at least 1"),
    ("2.5", "--threads '2.5': give a whole number of threads, at least 1"),
    (2.0, "--threads 2.0: give a whole number of threads, at least 1"),
    (True, "--threads True: give a whole number of threads, at least 1")])
def test_bad_values_are_refused_by_name(value, message):
    with pytest.raises(threads.ThreadsError) as error:
        threads.choose(value, 2, 1, "cpu")
    assert str(error.value) == message


@pytest.mark.parametrize("value", ["0", "-1", "abc"])
def test_bad_threads_on_the_command_lines_give_one_line(value, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert train_main(["--agent", RANDOM, "--environment", PENDULUM, f"--threads={value}"]) == 2
    out, err = capsys.readouterr()
    expected = threads.ThreadsError
    with pytest.raises(expected) as error:
        threads.parse(value)
    assert err == f"Error: {error.value}\n" and not out
    assert not os.listdir(tmp_path)  # refused before anything is written
    assert play_main(["--agent", RANDOM, "--environment", PENDULUM, "--episodes", "1",
                      f"--threads={value}"]) == 2
    out, err = capsys.readouterr()
    assert err == f"Error: {error.value}\n" and not out


def test_the_default_is_one_thread_whatever_torch_had_and_is_recorded(tmp_path, monkeypatch):
    """Without --threads a run sets torch to the rule's one thread, even from torch's own
    count, and records it; the same command then gives the same numbers on an idle machine and
    a busy one (the rule reads nothing of the machine's load)."""
    monkeypatch.chdir(tmp_path)
    trainer = "tonic_trl.Trainer(steps=100, epoch_steps=100, test_episodes=1, show_progress=False)"
    torch.set_num_threads(2)
    assert train_main(["--agent", RANDOM, "--environment", PENDULUM, "--trainer", trainer]) == 0
    assert torch.get_num_threads() == threads.DEFAULT_THREADS == 1
    config = yaml.safe_load(open(tmp_path / "Pendulum-v1" / "UniformRandom" / "0" / "config.yaml"))
    assert config["threads"] is None and config["resolved"]["threads"] == 1


def test_usable_cores_follow_the_cgroup_quota(tmp_path, monkeypatch):
    affinity = len(os.sched_getaffinity(0))
    cgroup_file = tmp_path / "cgroup"
    root = tmp_path / "fs"
    # v2: the quota of an ancestor bounds the process's cgroup too.
    (root / "a" / "b").mkdir(parents=True)
    cgroup_file.write_text("0::/a/b\n")
    (root / "a" / "b" / "cpu.max").write_text("max 100000\n")
    assert threads.cgroup_quota(str(root), str(cgroup_file)) is None
    assert threads.usable_cores(str(root), str(cgroup_file)) == affinity
    (root / "a" / "cpu.max").write_text("150000 100000\n")
    assert threads.cgroup_quota(str(root), str(cgroup_file)) == 1.5
    assert threads.usable_cores(str(root), str(cgroup_file)) == 1  # whole cores, never more than the quota
    (root / "a" / "cpu.max").write_text("50000 100000\n")
    assert threads.usable_cores(str(root), str(cgroup_file)) == 1  # at least one
    # v1: cpu.cfs_quota_us over cpu.cfs_period_us, -1 for none.
    v1 = root / "cpu,cpuacct" / "job"
    v1.mkdir(parents=True)
    cgroup_file.write_text("4:memory:/job\n3:cpu,cpuacct:/job\n")
    (v1 / "cpu.cfs_period_us").write_text("100000\n")
    (v1 / "cpu.cfs_quota_us").write_text("-1\n")
    assert threads.cgroup_quota(str(root), str(cgroup_file)) is None
    (v1 / "cpu.cfs_quota_us").write_text("300000\n")
    assert threads.cgroup_quota(str(root), str(cgroup_file)) == 3.0
    assert threads.usable_cores(str(root), str(cgroup_file)) == min(affinity, 3)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2, 3, 4, 5})
    assert threads.usable_cores(str(root), str(cgroup_file)) == 3
    assert threads.usable_cores(str(root), str(tmp_path / "missing")) == 6


def test_the_scheduler_counts_this_process():
    before = threads.scheduler_seconds()
    if before is None:
        pytest.skip("no per-thread schedstat here")
    end = sum(range(3 * 10 ** 6))  # some CPU work
    after = threads.scheduler_seconds()
    assert end > 0 and after[0] > before[0] and after[1] >= before[1]


class Readings:
    """A made-up scheduler: (running, waiting) seconds, one reading per call."""

    def __init__(self, *readings):
        self.readings = list(readings)

    def __call__(self):
        return self.readings.pop(0)


def test_the_sharing_warning_comes_once_and_says_what_to_do(capsys):
    check = threads.SharingCheck(Readings((0.0, 0.0), (3.0, 1.0), (4.0, 9.0), (9.0, 12.0), (20.0, 40.0)))
    assert check(threads=2, cores=2) is None  # the first reading
    assert check(threads=2, cores=2) is None  # waited a third as long as it ran: not slowed much
    assert check(threads=2, cores=2) is None  # under SHARED_MINIMUM_SECONDS of running: too short to say
    message = check(threads=2, cores=2)  # 3 s waiting beside 5 s running
    assert message is not None and message.startswith("this run waited for a CPU core 60% as long as it ran")
    assert "use --threads 1 and run at most 2 such run(s) at once" in message
    assert check(threads=2, cores=2) is None  # once
    assert capsys.readouterr().out.count("Warning: this run waited") == 1
    one = threads.SharingCheck(Readings((0.0, 0.0), (4.0, 4.0)))
    assert one(threads=1, cores=2) is None
    assert "--threads 1" not in one(threads=1, cores=2)


def test_the_trainer_checks_sharing_at_each_epoch(tmp_path, monkeypatch, capsys):
    """A run slowed by sharing in its third epoch (the first takes the first reading): one
    warning; a --threads above the usable cores gets one warning naming the count used."""
    monkeypatch.chdir(tmp_path)
    cores = threads.usable_cores()
    readings = Readings((0.0, 0.0), (10.0, 0.0), *[(10.0 * step, 10.0 * (step - 1)) for step in range(2, 10)])
    monkeypatch.setattr(threads, "scheduler_seconds", readings)
    code = train_main(["--agent", RANDOM, "--environment", PENDULUM, "--threads", str(cores + 7),
                       "--trainer", "tonic_trl.Trainer(steps=800, epoch_steps=200, test_episodes=1, "
                       "show_progress=False)"])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert out.count(f"Warning: --threads {cores + 7} is more than the {cores} core(s)") == 1
    assert out.count("Warning: this run waited for a CPU core 100% as long as it ran") == 1
    tables = [match.start() for match in re.finditer(r"\n  epochs +\d+\n", out)]
    assert len(tables) == 4 and tables[2] < out.index("Warning: this run waited") < tables[3]  # after epoch 3's
    assert len(readings.readings) == 10 - 3  # one per epoch until the warning, none after
    assert torch.get_num_threads() == cores
    config = yaml.safe_load(open(tmp_path / "Pendulum-v1" / "UniformRandom" / "0" / "config.yaml"))
    assert config["threads"] == cores + 7 and config["resolved"]["threads"] == cores


REPORTER = '''
import os

import gymnasium
import numpy as np
import torch


class Reporter(gymnasium.Env):
    """Each process that builds one writes down its torch threads and OpenMP wait policy."""

    observation_space = gymnasium.spaces.Box(-1, 1, (3,), np.float32)
    action_space = gymnasium.spaces.Box(-1, 1, (1,), np.float32)

    def __init__(self):
        with open(f"threads-{os.getpid()}.txt", "w") as file:
            file.write(f"{torch.get_num_threads()} {os.environ.get('OMP_WAIT_POLICY')}")

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(3, np.float32), {}

    def step(self, action):
        return np.zeros(3, np.float32), 0.0, False, False, {}

'''
# A TonicEnv of Reporters (the factory travels to the workers by reference: PYTHONPATH has it).
REPORTER_ENV = "tonic_trl.envs.builders.build(threads_reporter.Reporter, 'Reporter', lambda raw: 50)"
AFTER = "open('trainer.txt', 'w').write(f'{__import__(\"os\").getpid()} {__import__(\"torch\").get_num_threads()}')"


def test_threads_in_the_trainer_and_every_worker_kept_on_resume(tmp_path):
    """`--threads 1` with two worker processes: 1 torch thread in the trainer and in each worker,
    all with the passive wait policy, though OMP_NUM_THREADS says 2 to every process. A run
    with `--threads 2` (no workers, to spare the time) keeps its 2 on a resume."""
    if threads.usable_cores() < 2:
        pytest.skip("needs 2 usable cores")
    (tmp_path / "threads_reporter.py").write_text(REPORTER)
    environment = {key: value for key, value in os.environ.items() if key != "OMP_WAIT_POLICY"}
    environment.update(OMP_NUM_THREADS="2", MKL_NUM_THREADS="2",
                       PYTHONPATH=os.pathsep.join([ROOT, str(tmp_path)]))

    def train(*flags, steps=100, workers=0):
        """The trainer's torch threads; the workers' must be 1."""
        for file in glob.glob(str(tmp_path / "threads-*.txt")):
            os.remove(file)
        process = subprocess.run(
            [sys.executable, "-m", "tonic_trl.train", *flags, "--after_training", AFTER, "--trainer",
             f"tonic_trl.Trainer(steps={steps}, epoch_steps=100, test_episodes=1, show_progress=False)"],
            cwd=tmp_path, env=environment, capture_output=True, text=True, timeout=300)
        assert process.returncode == 0, process.stdout + process.stderr
        trainer_pid, trainer_threads = (tmp_path / "trainer.txt").read_text().split()
        reports = {os.path.basename(file)[8:-4]: open(file).read().split()
                   for file in glob.glob(str(tmp_path / "threads-*.txt"))}
        assert reports.pop(trainer_pid) == [trainer_threads, "PASSIVE"]  # its envs are built in it too
        assert len(reports) == workers and all(report == ["1", "PASSIVE"] for report in reports.values()), reports
        return int(trainer_threads)

    new = ["--agent", RANDOM, "--environment", REPORTER_ENV, "--header", "import threads_reporter",
           "--environment_name", "Reporter"]
    assert train(*new, "--parallel", "2", "--threads", "1", "--name", "One", workers=2) == 1
    assert train(*new, "--threads", "2", "--name", "Two") == 2
    run_path = os.path.join("Reporter", "Two", "0")
    config = yaml.safe_load(open(tmp_path / run_path / "config.yaml"))
    assert config["threads"] == 2 and config["resolved"]["threads"] == 2
    assert train("--path", run_path, steps=200) == 2
    assert len(yaml.safe_load(open(tmp_path / run_path / "config.yaml"))["resumes"]) == 1
