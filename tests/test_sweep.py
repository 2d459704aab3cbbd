"""Tests of the seed sweep, `benchmark/sweep.py`: run folders, skipping complete runs, recomputing
and resuming damaged ones, the dry run, failures, bad input, and the Ray backend on a local
Ray instance started here.

Runs are tiny (400 steps of Pendulum / MountainCar with a random agent); each is one
`python -m tonic_trl.train` process, as in a real sweep.
"""

import glob
import os
import select
import signal
import shlex
import socket
import subprocess
import sys
import tempfile
import time

import yaml

import pytest
import yaml

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)  # benchmark/ is not installed: it lives in the repository
from benchmark import sweep  # noqa: E402
from benchmark.sweeping import backends, inputs, runs  # noqa: E402
from helpers import read_log, without_time  # noqa: E402

TRAINER = ("tonic_trl.Trainer(steps=400, epoch_steps=200, save_steps=200, test_episodes=1, "
           "show_progress=False)")
PENDULUM = "tonic_trl.envs.Gym('Pendulum-v1', max_episode_steps=100)"
CAR = "tonic_trl.envs.Gym('MountainCarContinuous-v0', max_episode_steps=100)"
RUNS = [os.path.join(env, "NormalRandom", seed) for env in ("Pendulum-v1", "MountainCarContinuous-v0")
        for seed in "01"]


def arguments(root, *extra, envs=(PENDULUM, CAR), seeds="0-1"):
    return ["--agents", "NormalRandom", "--environments", *envs, "--seeds", seeds,
            "--trainer", TRAINER, "--root", str(root), *extra]


def run(capsys, argv):
    capsys.readouterr()
    code = sweep.main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def assert_complete(path):
    assert os.path.isfile(os.path.join(path, "config.yaml")), path
    assert [float(row["train/steps"]) for row in read_log(path)] == [200, 400], path
    assert sorted(os.listdir(os.path.join(path, "checkpoints"))) == ["step_200.pt", "step_400.pt"], path
    assert os.path.isfile(os.path.join(path, "sweep.log")), path


def test_sweep_runs_skips_recomputes_and_resumes(tmp_path, capsys):
    root = tmp_path / "runs"
    code, out, err = run(capsys, arguments(root, "--workers", "2"))
    assert code == 0, out + err
    assert sorted(glob.glob("*/*/*", root_dir=root)) == sorted(RUNS)
    for rel in RUNS:
        assert_complete(root / rel)
    config = yaml.safe_load((root / RUNS[0] / "config.yaml").read_text())
    assert config["resolved"]["trainer"] == TRAINER and config["resolved"]["seed"] == 0
    log = (root / RUNS[0] / "sweep.log").read_text()
    assert f"(sweep process {os.getpid()})" in log and "==== exit 0" in log
    # Two runs at once: each applies train's own rule, one thread, and records it.
    assert "-m tonic_trl.train" in log and "--threads" not in log
    assert config["resolved"]["threads"] == 1
    # The final table: one line per agent x env with 2 finished seeds and a score.
    lines = {line.split()[0]: line for line in out.splitlines()[1:]}
    assert set(lines) == {"Pendulum-v1", "MountainCarContinuous-v0"}
    assert all(" 2/2 " in line and " ± " in line for line in lines.values()), out
    scores = [float(read_log(root / rel)[-1]["test/episode_score/mean"]) for rel in RUNS[:2]]
    mean = sum(scores) / 2
    assert lines["Pendulum-v1"].split()[3] == f"{mean:.4g}"

    # Rerunning skips the four runs: nothing is written.
    mtimes = {rel: os.stat(root / rel / "log.csv").st_mtime_ns for rel in RUNS}
    code, out, err = run(capsys, arguments(root))
    assert code == 0 and "4 complete, 0 to resume, 0 to restart, 0 new" in err, err
    assert {rel: os.stat(root / rel / "log.csv").st_mtime_ns for rel in RUNS} == mtimes

    # Damage two runs: a deleted log, a lost last checkpoint; and, for the dry run only, a
    # third that lost all its checkpoints.
    lost_log, lost_last, no_checkpoint, intact = (root / rel for rel in RUNS)
    os.remove(lost_log / "log.csv")
    os.remove(lost_last / "checkpoints" / "step_400.pt")
    full_rows = read_log(lost_last)  # it still has the row of step 400, past its last checkpoint
    os.rename(no_checkpoint / "checkpoints", tmp_path / "checkpoints")

    code, out, err = run(capsys, arguments(root, "--dry-run"))
    assert code == 0 and not err
    commands = [line for line in out.splitlines() if not line.startswith("#")]
    assert len(commands) == 3
    assert commands[1].endswith(f" -m tonic_trl.train --path {RUNS[1]} --checkpoint last")
    assert "--agent" in commands[0] and "--agent" in commands[2]
    assert (f"# {lost_log}: checkpoints up to step 400 but no log.csv: it would be moved aside to "
            f"{root}{os.sep}.sweep{os.sep}discarded{os.sep}") in out
    assert f"# {lost_last}: resumes from step 200" in out
    assert f"# {no_checkpoint}: a log.csv but no checkpoint: it would be moved aside" in out
    assert f"# {intact}: complete (step 400), skipped" in out
    assert not (root / ".sweep" / "discarded").exists()  # (.sweep/locks holds the runs' locks)
    os.rename(tmp_path / "checkpoints", no_checkpoint / "checkpoints")

    code, out, err = run(capsys, arguments(root))
    assert code == 0, out + err
    assert "2 complete, 1 to resume, 1 to restart, 0 new" in err
    for path in (lost_log, lost_last, no_checkpoint, intact):
        assert_complete(path)
    for path in (no_checkpoint, intact):
        assert os.stat(path / "log.csv").st_mtime_ns == mtimes[os.path.relpath(path, root)]
    # The resume was exact: the same rows, the step-400 row once, not twice.
    assert without_time(read_log(lost_last)) == without_time(full_rows)
    assert len(yaml.safe_load((lost_last / "config.yaml").read_text())["resumes"]) == 1
    assert "resuming from step 200" in (lost_last / "sweep.log").read_text()
    # The restarted run was moved aside, not deleted.
    (stamp,) = os.listdir(root / ".sweep" / "discarded")
    moved = root / ".sweep" / "discarded" / stamp
    assert sorted(glob.glob("*/*/*", root_dir=moved)) == [RUNS[0]]
    assert sorted(os.listdir(moved / RUNS[0] / "checkpoints")) == ["step_200.pt", "step_400.pt"]
    assert "Moved 1 incomplete run(s) aside" in out


def test_moving_a_run_aside_hides_its_log_from_plot(tmp_path):
    spec = {"root": str(tmp_path), "rel": os.path.join("Pendulum-v1", "NormalRandom", "0"), "stamp": "now"}
    path = tmp_path / spec["rel"]
    path.mkdir(parents=True)
    (path / "log.csv").write_text("train/steps\n200\n")
    for _ in range(2):  # a second one with the same stamp goes next to the first
        target = runs.move_aside(spec)
        assert not path.exists() and os.path.isfile(os.path.join(target, "log.csv.discarded"))
        path.mkdir(parents=True)
        (path / "log.csv").write_text("train/steps\n200\n")
    assert target.endswith(".1")
    assert not glob.glob("**/log.csv", root_dir=tmp_path / ".sweep", recursive=True)


def test_seeds():
    assert inputs.parse_seeds(["0-3"]) == [0, 1, 2, 3]
    assert inputs.parse_seeds(["0,2,5"]) == [0, 2, 5]
    assert inputs.parse_seeds(["0-2,7", "1", "9"]) == [0, 1, 2, 7, 9]
    assert inputs.parse_seeds(["4-4"]) == [4]


NAN_HEADER = """
import torch, tonic_trl
open('threads-%d.txt' % __import__('os').getpid(), 'w').write(str(torch.get_num_threads()))
class NaNLoss(tonic_trl.agents.NormalRandom):
    def update(self, batch, steps):
        return {'loss': float('nan')}
"""


def test_a_failed_run_gives_exit_1_and_is_listed(tmp_path, capsys, monkeypatch):
    """The header also records the torch threads of the process that runs it."""
    monkeypatch.chdir(tmp_path)  # the sweep runs the header too, to check the snippets
    root = tmp_path / "runs"
    argv = ["--header", NAN_HEADER, "--agents", "NaNLoss()", "--environments", PENDULUM,
            "--trainer", TRAINER, "--root", str(root), "--workers", "2"]
    code, out, err = run(capsys, argv)
    assert code == 1, out + err
    path = root / "Pendulum-v1" / "NaNLoss" / "0"
    assert "1 of 1 runs failed" in out
    assert f"{path}: exit 2: Error: non-finite value in 'loss'" in out
    assert f"failed: {os.path.join('Pendulum-v1', 'NaNLoss', '0')}: exit 2" in err  # above the bar
    (row,) = [line.split() for line in out.splitlines() if line.startswith("Pendulum-v1")]
    assert row == ["Pendulum-v1", "NaNLoss", "0/1", "-"]
    assert "Traceback" not in err and "non-finite" in (path / "sweep.log").read_text()
    # train's own rule decides; the summary says so.
    assert "1 worker(s) of 1 thread(s) (tonic_trl/threads.py's rule)" in err
    (threads,) = glob.glob("threads-*.txt", root_dir=root)
    recorded = yaml.safe_load((path / "config.yaml").read_text())["resolved"]["threads"]
    assert int((root / threads).read_text()) == recorded == 1


@pytest.mark.parametrize("entry", [["-m", "benchmark.sweep"], [os.path.join("benchmark", "sweep.py")]])
def test_both_entry_points(entry):
    process = subprocess.run([sys.executable, *entry, "--help"], cwd=ROOT, capture_output=True, text=True,
                             timeout=60)
    assert process.returncode == 0 and "--backend {local,ray}" in process.stdout, process.stderr
    # torchrl's wheel installs a namespace package `benchmarks`, plural: it does not hide ours.
    assert sweep.__file__ == os.path.join(ROOT, "benchmark", "sweep.py")


def test_dry_run_prints_the_exact_commands_and_runs_nothing(tmp_path, capsys):
    root = tmp_path / "runs"
    argv = ["--agents", "NormalRandom", "Still=tonic_trl.agents.Constant()",
            "--environments", "Pendulum-v1", "walker-walk", "HopperBulletEnv-v0", "--seeds", "0,2",
            "--trainer", TRAINER, "--root", str(root), "--workers", "1", "--dry-run"]
    code, out, err = run(capsys, argv)
    assert code == 0 and not err
    lines = out.splitlines()
    assert len(lines) == 12
    assert lines[0] == (
        f"cd {root} && {sys.executable} -m tonic_trl.train "
        "--agent 'tonic_trl.agents.NormalRandom()' --environment 'tonic_trl.envs.Gym(\"Pendulum-v1\")' "
        f"--trainer '{TRAINER}' --seed 0 --name NormalRandom --environment_name Pendulum-v1")
    planned = set()
    for line in lines:
        words = shlex.split(line.split(" && ", 1)[1])
        flags = dict(zip(words[3::2], words[4::2]))
        assert words[:3] == [sys.executable, "-m", "tonic_trl.train"] and "--threads" not in flags
        assert flags["--trainer"] == TRAINER
        planned.add((flags["--name"], flags["--agent"], flags["--environment_name"], flags["--environment"],
                  flags["--seed"]))
    agents = {("NormalRandom", "tonic_trl.agents.NormalRandom()"), ("Still", "tonic_trl.agents.Constant()")}
    envs = {("Pendulum-v1", 'tonic_trl.envs.Gym("Pendulum-v1")'),
            ("walker-walk", 'tonic_trl.envs.ControlSuite("walker-walk")'),
            ("HopperBulletEnv-v0", 'tonic_trl.envs.Bullet("HopperBulletEnv-v0")')}
    assert planned == {(*agent, *env, seed) for agent in agents for env in envs for seed in ("0", "2")}
    assert not root.exists()


def test_wandb_flags_reach_every_new_run(tmp_path, capsys):
    code, out, err = run(capsys, arguments(tmp_path / "runs", "--dry-run", "--wandb", "offline",
                                           "--wandb_project", "bench"))
    assert code == 0, err
    commands = [shlex.split(line.split(" && ", 1)[1]) for line in out.splitlines()]
    assert len(commands) == 4
    for words in commands:
        flags = dict(zip(words[5::2], words[6::2]))
        assert flags["--wandb"] == "offline" and flags["--wandb_project"] == "bench"


def test_a_folder_holding_another_run_is_refused(tmp_path, capsys):
    root = tmp_path / "runs"
    path = root / "Pendulum-v1" / "NormalRandom" / "0"
    path.mkdir(parents=True)
    config = {"resolved": {"agent": "tonic_trl.agents.NormalRandom()", "environment": PENDULUM,
                           "test_environment": PENDULUM, "trainer": "tonic_trl.Trainer(steps=800)",
                           "header": None, "parallel": 1, "sequential": 1, "seed": 0,
                           "name": "NormalRandom", "environment_name": "Pendulum-v1"}}
    (path / "config.yaml").write_text(yaml.safe_dump(config))
    (path / "log.csv").write_text("train/steps\n200\n")
    code, out, err = run(capsys, arguments(root, envs=(PENDULUM,), seeds="0"))
    assert code == 2 and not out
    assert err.splitlines() == [f"Error: {path} holds a run with another trainer ('tonic_trl.Trainer(steps=800)'; "
                                f"this sweep: {TRAINER!r}): move it away or use another --root"]
    assert sorted(os.listdir(path)) == ["config.yaml", "log.csv"]


def free_port():
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


BAD_INPUTS = {
    "unknown agent": (["--agents", "NoSuchAgent"], "unknown agent 'NoSuchAgent'"),
    "not an agent": (["--agents", "tonic_trl.Trainer()"], "gave a Trainer, not a tonic_trl agent"),
    "broken agent snippet": (["--agents", "tonic_trl.agents.NormalRandm()"], "did you mean NormalRandom"),
    "unknown gym env": (["--environments", "Pendulm-v1"], "unknown gymnasium env 'Pendulm-v1'; did you mean"),
    "unknown control suite task": (["--environments", "walker-wlk"], "unknown ControlSuite task 'walker-wlk'"),
    "unknown suite": (["--environments", "foo"], "can't tell which suite the env 'foo' is from"),
    "empty seed range": (["--seeds", "5-3"], "the range 5-3 is empty"),
    "bad seed": (["--seeds", "one"], "'one' is not a seed or a range"),
    "no workers": (["--workers", "0"], "--workers must be at least 1"),
    "address without ray": (["--address", "127.0.0.1:6379"], "--address and --cpus-per-run are for --backend ray"),
    "wandb project without wandb": (["--wandb_project", "bench"], "--wandb_project and --wandb_entity are for W&B"),
    "missing argument": (["--environments"], "expected at least one argument"),
    "unreachable ray": (["--backend", "ray", "--address", "PORT"], "cannot reach a Ray cluster at 127.0.0.1:"),
    "ray not installed": (["--backend", "ray", "--address", "127.0.0.1:6379"], "pip install -e '.[ray]'"),
    "silent ray address": (["--backend", "ray", "--address", "SILENT"],
                           "accepts connections but does not answer as a Ray cluster (no gRPC reply within 1 s)"),
}


@pytest.mark.parametrize("case", BAD_INPUTS)
def test_bad_input_gives_exit_2_and_one_line(tmp_path, capsys, monkeypatch, case):
    extra, message = BAD_INPUTS[case]
    if case == "unreachable ray":
        pytest.importorskip("ray", reason="the ray extra is not installed")
        extra = [f"127.0.0.1:{free_port()}" if word == "PORT" else word for word in extra]
    if case == "ray not installed":
        monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    if case == "silent ray address":  # a port that accepts connections and never answers
        pytest.importorskip("ray", reason="the ray extra is not installed")
        listener = socket.socket()
        listener.bind(("127.0.0.1", 0))
        listener.listen(4)
        monkeypatch.setattr(backends, "PROBE_SECONDS", 1)
        extra = [f"127.0.0.1:{listener.getsockname()[1]}" if word == "SILENT" else word for word in extra]
    argv = ["--agents", "NormalRandom", "--environments", PENDULUM, "--trainer", TRAINER,
            "--root", str(tmp_path / "runs")]
    for flag in [word for word in extra if word.startswith("--")]:
        if flag in argv:  # the case's value replaces the default one
            index = argv.index(flag)
            del argv[index:index + 2]
    code, out, err = run(capsys, argv + extra)
    assert code == 2
    assert not out
    assert len(err.splitlines()) == 1 and err.startswith("Error: ") and message in err, err
    assert not (tmp_path / "runs").exists()


HEAD = """
import sys, ray
ray.init(num_cpus=2, include_dashboard=False, object_store_memory=80 * 1024 ** 2, _temp_dir=sys.argv[1],
         _node_ip_address="127.0.0.1", logging_level="ERROR")
print("ADDRESS", ray.get_runtime_context().gcs_address, flush=True)
sys.stdin.readline()  # until the test closes stdin
ray.shutdown()
"""


# Ray replaces 127.0.0.1 by the machine's outward address unless told it is a one-machine
# cluster, as on macOS and Windows; the driver must be told the same to find the local raylet.
RAY_LOCAL_ONLY = dict(os.environ, RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0")


@pytest.fixture(scope="module")
def ray_head():
    """A local Ray instance (2 CPUs, no dashboard, on 127.0.0.1) in a process of its own, shared
    by the Ray tests (a start costs seconds of CPU; a killed task's worker is Ray's to replace);
    shut down by closing its stdin, killed (its process group only) if it does not stop."""
    pytest.importorskip("ray", reason="ray is not installed (pip install -e '.[ray]')")
    temp_dir = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's socket paths have a length limit
    head = subprocess.Popen([sys.executable, "-c", HEAD, temp_dir], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            start_new_session=True, env=RAY_LOCAL_ONLY)
    try:
        deadline, address = time.monotonic() + 120, None
        while address is None and time.monotonic() < deadline and head.poll() is None:
            if select.select([head.stdout], [], [], 1)[0]:
                line = head.stdout.readline()
                if line.startswith("ADDRESS"):
                    address = line.split()[1]
        assert address, "the local Ray instance did not start"
        yield address
    finally:
        head.stdin.close()
        try:
            head.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, 9)
            head.wait()
        subprocess.run(["rm", "-rf", temp_dir])


@pytest.mark.slow  # the README's Ray block runs a sweep on Ray in the default suite (test_readme_blocks.py)
def test_ray_backend_runs_the_sweep_as_ray_tasks(tmp_path, ray_head):
    """Through `python -m benchmark.sweep`, against the Ray instance at 127.0.0.1."""
    assert ray_head.startswith("127.0.0.1:")
    host, port = ray_head.split(":")
    assert backends.answers_grpc(host, int(port))  # the probe that tells a silent port from Ray's head
    root = tmp_path / "runs"
    driver = subprocess.Popen([sys.executable, "-m", "benchmark.sweep",
                               *arguments(root, "--backend", "ray", "--address", ray_head, "--cpus-per-run", "1")],
                              cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env=RAY_LOCAL_ONLY)
    try:
        out, err = driver.communicate(timeout=400)
    finally:
        reap(driver)
    assert driver.returncode == 0, out + err
    assert f"4 new; Ray at {ray_head}, 1 CPU(s) and 1 thread(s) per run" in err
    assert sorted(glob.glob("*/*/*", root_dir=root)) == sorted(RUNS)
    pids = set()
    for rel in RUNS:
        assert_complete(root / rel)
        log = (root / rel / "sweep.log").read_text()
        pids.add(log.split("(sweep process ")[1].split(")")[0])
    # Each run was started by a Ray worker process, not by the driver.
    assert str(driver.pid) not in pids and len(pids) >= 1
    assert [line.split()[2] for line in out.splitlines()[1:]] == ["2/2", "2/2"], out


# A run slow enough to be caught mid-run: the trainer sleeps after each checkpoint.
SLOW_HEADER = """
import time, tonic_trl
class SlowTrainer(tonic_trl.Trainer):
    def save(self):
        path = super().save()
        time.sleep(0.4)
        return path
"""
SLOW_TRAINER = "SlowTrainer(steps=2000, epoch_steps=200, save_steps=200, test_episodes=1, show_progress=False)"
SLOW_RUN = os.path.join("Pendulum-v1", "NormalRandom", "0")


def slow_arguments(root, *extra):
    return ["--header", SLOW_HEADER, "--agents", "NormalRandom", "--environments", PENDULUM, "--seeds", "0",
            "--trainer", SLOW_TRAINER, "--root", str(root), *extra]


def reap(*processes):
    """Kills and waits for those of `processes` still running (a test's cleanup, on any exit)."""
    for process in processes:
        if process.poll() is None:
            process.kill()
            process.wait()


def wait_for_checkpoint(driver, path, step, timeout=300):
    """Waits while `driver` runs until the run at `path` has a checkpoint at `step` or later;
    returns the last checkpoint's step."""
    from tonic_trl.checkpoint import available_steps
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not (available_steps(path) and available_steps(path)[-1] >= step):
        assert driver.poll() is None, driver.communicate()
        time.sleep(0.1)
    return available_steps(path)[-1]


def sweep_processes(path):
    """The pids of the sweep processes (local or Ray workers) that started the run, in order."""
    log = (path / "sweep.log").read_text()
    return [line.split("(sweep process ")[1].split(")")[0] for line in log.splitlines()
            if line.startswith("==== ") and "(sweep process " in line]


def test_ray_retries_a_lost_worker_and_the_run_resumes_from_its_checkpoint(tmp_path, ray_head, capsys):
    """kill -9 of the Ray worker process running a run (its train process dies with it):
    Ray retries the task, which resumes the run from its last checkpoint; the final log
    equals the one of an uninterrupted run."""
    reference_root = tmp_path / "reference"
    code, out, err = run(capsys, slow_arguments(reference_root))
    assert code == 0, out + err
    root = tmp_path / "runs"
    driver = subprocess.Popen([sys.executable, "-m", "benchmark.sweep",
                               *slow_arguments(root, "--backend", "ray", "--address", ray_head, "--cpus-per-run", "1")],
                              cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env=RAY_LOCAL_ONLY)
    path = root / SLOW_RUN
    try:
        killed = wait_for_checkpoint(driver, path, 400)
        assert 400 <= killed < 2000, "the run ended before it could be killed"
        (worker,) = sweep_processes(path)
        os.kill(int(worker), signal.SIGKILL)
        out, err = driver.communicate(timeout=400)
    finally:
        reap(driver)
    assert driver.returncode == 0, out + err
    first, second = sweep_processes(path)
    assert first == worker and second != worker  # a new Ray worker ran the retry
    log = (path / "sweep.log").read_text()
    assert "resume: resuming from step" in log, log
    config = yaml.safe_load((path / "config.yaml").read_text())
    (resume,) = config["resumes"]  # resumed once, from a checkpoint past the one the kill found
    assert int(resume["checkpoint"].rsplit("step_", 1)[1].split(".")[0]) >= killed
    assert without_time(read_log(path)) == without_time(read_log(reference_root / SLOW_RUN))
    assert [float(row["train/steps"]) for row in read_log(path)] == list(range(200, 2001, 200))


def test_two_sweeps_on_one_root_run_each_run_once(tmp_path):
    """Two sweeps started at once on the same root: the lock per run makes the second wait
    for the first's runs and then skip them; nothing runs twice, every log is complete."""
    root = tmp_path / "runs"
    runs = [os.path.join(env, "NormalRandom", seed) for env in ("Pendulum-v1",) for seed in "01"]
    argv = [arg for arg in slow_arguments(root, "--workers", "2")]
    argv[argv.index("--seeds") + 1] = "0-1"
    trainer = SLOW_TRAINER.replace("steps=2000", "steps=800")
    argv[argv.index("--trainer") + 1] = trainer
    sweeps = [subprocess.Popen([sys.executable, "-m", "benchmark.sweep", *argv], cwd=ROOT, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outputs = []
    try:
        for process in sweeps:
            outputs.append(process.communicate(timeout=400))
    finally:
        reap(*sweeps)
    for process, (out, err) in zip(sweeps, outputs):
        assert process.returncode == 0, out + err
    assert sum("waited for another sweep that was running them" in out for out, _ in outputs) >= 1, outputs
    for rel in runs:
        path = root / rel
        assert len(sweep_processes(path)) == 1, (path / "sweep.log").read_text()  # started once
        assert (path / "sweep.log").read_text().count("==== exit 0") == 1
        assert [float(row["train/steps"]) for row in read_log(path)] == [200, 400, 600, 800]
        assert "resumes" not in yaml.safe_load((path / "config.yaml").read_text())


def test_a_killed_local_sweep_takes_its_trainings_with_it(tmp_path, capsys):
    """kill -9 of a local sweep mid-run: its train process dies too (no orphan keeps the run
    folder's lock), so the same command run again resumes the run, exactly."""
    import fcntl
    reference_root, root = tmp_path / "reference", tmp_path / "runs"
    code, out, err = run(capsys, slow_arguments(reference_root))
    assert code == 0, out + err
    driver = subprocess.Popen([sys.executable, "-m", "benchmark.sweep", *slow_arguments(root)], cwd=ROOT,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    path = root / SLOW_RUN
    try:
        assert 400 <= wait_for_checkpoint(driver, path, 400) < 2000, "the run ended before it could be killed"
        driver.kill()
    finally:
        reap(driver)
    with open(path / ".lock") as lock:  # free once the train process is gone
        deadline = time.monotonic() + 30
        while True:
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except OSError:
                assert time.monotonic() < deadline, "the train process outlived its killed sweep"
                time.sleep(0.1)
        fcntl.flock(lock, fcntl.LOCK_UN)
    steps = [float(row["train/steps"]) for row in read_log(path)]
    assert steps[-1] < 2000  # it did not go on training
    code, out, err = run(capsys, slow_arguments(root))
    assert code == 0 and "1 to resume" in err, out + err
    assert without_time(read_log(path)) == without_time(read_log(reference_root / SLOW_RUN))


SLOW_CHECKPOINT_HEADER = """
import time, tonic_trl
class SlowTrainer(tonic_trl.Trainer):
    def _write_checkpoint(self):
        time.sleep(3)  # longer than a terminal user waits before a second Ctrl-C
        return super()._write_checkpoint()
"""


def test_ctrl_c_stops_each_run_at_its_interrupt_checkpoint(tmp_path):
    """A terminal's Ctrl-C (SIGINT to the sweep's process group) reaches the sweep alone, as each
    run has its own session; the sweep sends each run one SIGINT, so a run whose checkpoint
    takes a while still saves it where it stopped, rather than being cut short by a second
    signal."""
    from tonic_trl.checkpoint import available_steps
    root = tmp_path / "runs"
    trainer = "SlowTrainer(steps=100000, epoch_steps=200, save_steps=100000, test_episodes=1, show_progress=False)"
    flags = ["--header", SLOW_CHECKPOINT_HEADER, "--agents", "NormalRandom", "--environments", PENDULUM,
             "--seeds", "0", "--trainer", trainer, "--root", str(root)]
    driver = subprocess.Popen([sys.executable, "-m", "benchmark.sweep", *flags], cwd=ROOT, start_new_session=True,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    path = root / SLOW_RUN
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and not ((path / "log.csv").exists() and len(read_log(path)) >= 1):
            assert driver.poll() is None, driver.communicate()
            time.sleep(0.2)
        os.killpg(driver.pid, signal.SIGINT)
        out, err = driver.communicate(timeout=300)
    finally:
        reap(driver)
    assert driver.returncode == sweep.INTERRUPTED, out + err
    steps = available_steps(path)
    assert steps and 200 <= steps[-1] < 100000, (steps, (path / "sweep.log").read_text())
    assert "rerun the same command" in err
