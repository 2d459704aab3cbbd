"""Tests of the training loop and `python -m tonic_trl.train`: end-to-end runs and their files,
determinism, exact resume, wandb offline, hooks, bad inputs, NaN stops and safe checkpoints.

Runs are tiny (a few thousand Pendulum steps) and go in-process through
`tonic_trl.train.main`, except for one subprocess test of the module entry point.
Run folders are relative to the CWD, which every test moves to its own tmp_path.
"""

import glob
import importlib.metadata
import os
import shutil
import subprocess
import sys

import gymnasium
import pytest
import tensordict
import torch
import torchrl
import yaml

import tonic_trl
from tonic_trl import checkpoint
from tonic_trl.envs.control_suite import RUN_PATH_VARIABLE
from tonic_trl.train import main, train
from tonic_trl.trainer import Trainer, TrainingError

from helpers import TIME_COLUMNS, assert_same, in_folder, read_log, read_log_with_header, without_time

PENDULUM = "tonic_trl.envs.Gym('Pendulum-v1')"
CARTPOLE = "tonic_trl.envs.ControlSuite('cartpole-balance')"
NORMAL = "tonic_trl.agents.NormalRandom()"
OU = "tonic_trl.agents.OrnsteinUhlenbeck()"
STATS = ("mean", "std", "min", "max", "size")


def trainer(steps=2000, epoch_steps=1000, save_steps=1000, test_episodes=1, **options):
    extra = "".join(f", {key}={value!r}" for key, value in options.items())
    return (f"tonic_trl.Trainer(steps={steps}, epoch_steps={epoch_steps}, save_steps={save_steps}, "
            f"test_episodes={test_episodes}, show_progress=False{extra})")


def argv(agent=NORMAL, env=PENDULUM, trainer_=None, **flags):
    """The command line of a tiny run; flags=None are left out."""
    arguments = []
    if agent is not None:
        arguments += ["--agent", agent]
    if env is not None:
        arguments += ["--environment", env]
    arguments += ["--trainer", trainer_ or trainer()]
    for flag, value in flags.items():
        if value is not None:
            arguments += [f"--{flag}", str(value)]
    return arguments


def run(capsys, arguments):
    """main(arguments) in this process; returns (exit code, stdout, stderr)."""
    capsys.readouterr()
    code = main(arguments)
    out, err = capsys.readouterr()
    return code, out, err


def run_ok(capsys, arguments):
    code, out, err = run(capsys, arguments)
    assert code == 0, err
    return out


def column(rows, key):
    return [float(row[key]) for row in rows]


def checkpoint_names(path):
    return sorted(os.listdir(os.path.join(path, "checkpoints")),
                  key=lambda name: int(name.split("_")[1].split(".")[0]))


def read_config(path):
    with open(os.path.join(path, "config.yaml")) as file:
        return yaml.safe_load(file)


def assert_one_line_error(code, err, *parts):
    assert code == 2, err
    assert "Traceback" not in err
    lines = err.rstrip("\n").split("\n")
    assert len(lines) == 1, f"expected one line on stderr, got:\n{err}"
    assert lines[0].startswith("Error: "), err
    for part in parts:
        assert part in lines[0], f"{part!r} not in {lines[0]!r}"
    return lines[0]


@pytest.fixture(autouse=True)
def in_tmp_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv(RUN_PATH_VARIABLE, str(tmp_path))  # train() sets it; restored afterwards
    return tmp_path


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """A finished 2000-step NormalRandom Pendulum run (checkpoints 1000 and 2000), to copy from."""
    root = tmp_path_factory.mktemp("finished")
    with in_folder(root):
        assert main(argv()) == 0
    return root / "Pendulum-v1" / "NormalRandom" / "0"


@pytest.fixture
def run_copy(finished_run, tmp_path):
    """A private copy of `finished_run`, relative to the CWD."""
    shutil.copytree(finished_run, tmp_path / "run")
    return "run"


# ---------------------------------------------------------------------------
# 1. End-to-end runs: files, columns, values, checkpoints


def expected_columns(train_episodes=True):
    columns = {"train/steps", "train/seconds", "train/steps_per_second", "train/episodes", "train/epochs",
               "train/epoch_seconds", "train/epoch_steps", "train/worker_steps"}
    stats = ["test/episode_score", "test/episode_length", "test/action", "train/action"]
    if train_episodes:
        stats += ["train/episode_score", "train/episode_length"]
    columns |= {f"{key}/{name}" for key in stats for name in STATS}
    return columns


def test_pendulum_end_to_end(capsys):
    arguments = argv()
    out = run_ok(capsys, arguments)
    path = os.path.join("Pendulum-v1", "NormalRandom", "0")
    assert sorted(os.listdir(path)) == [".lock", "checkpoints", "config.yaml", "log.csv"]
    assert open(os.path.join(path, ".lock")).read() == ""  # released: it names no process
    assert "episode score" in out  # the terminal table

    config = read_config(path)
    assert config["agent"] == NORMAL and config["environment"] == PENDULUM
    assert config["trainer"] == trainer()
    assert config["header"] is None and config["test_environment"] is None
    assert config["seed"] == 0 and config["parallel"] == 1 and config["sequential"] == 1
    resolved = config["resolved"]
    assert resolved["agent"] == NORMAL and resolved["environment"] == PENDULUM
    assert resolved["test_environment"] == PENDULUM and resolved["trainer"] == trainer()
    assert resolved["name"] == "NormalRandom" and resolved["environment_name"] == "Pendulum-v1"
    assert resolved["seed"] == 0
    assert resolved["versions"]["torch"] == str(torch.__version__)
    assert resolved["versions"]["torchrl"] == str(torchrl.__version__)
    assert resolved["versions"]["tensordict"] == str(tensordict.__version__)
    assert resolved["versions"]["gymnasium"] == str(gymnasium.__version__)
    assert resolved["versions"]["tonic_trl"] == tonic_trl.__version__
    assert resolved["versions"]["python"].count(".") == 2
    for simulator in ("mujoco", "dm-control", "pybullet"):  # all three are dependencies
        assert resolved["versions"][simulator] == importlib.metadata.version(simulator)
    package = os.path.dirname(tonic_trl.__file__)
    head = subprocess.run(["git", "-C", package, "rev-parse", "HEAD"], capture_output=True, text=True)
    if head.returncode == 0:  # a source checkout (as in CI): the run names its commit
        assert resolved["versions"]["tonic_trl_commit"].split("+")[0] == head.stdout.strip()
    else:
        assert "tonic_trl_commit" not in resolved["versions"]
    command = resolved["command"]
    assert "-m tonic_trl.train" in command and NORMAL in command and PENDULUM in command

    header, rows = read_log_with_header(path)
    assert header == sorted(header)
    assert set(header) == expected_columns()
    assert len(rows) == 2
    assert column(rows, "train/steps") == [1000, 2000]
    assert column(rows, "train/worker_steps") == [1000, 2000]
    assert column(rows, "train/epochs") == [1, 2]
    assert column(rows, "train/epoch_steps") == [1000, 1000]
    assert column(rows, "train/episodes") == [5, 10]  # Pendulum episodes last 200 steps
    assert column(rows, "train/episode_length/mean") == [200, 200]
    assert column(rows, "train/episode_length/size") == [5, 5]
    assert column(rows, "train/action/size") == [1000, 1000]  # one store per env step
    assert column(rows, "test/action/size") == [200, 200]
    assert column(rows, "test/episode_length/mean") == [200, 200]
    assert column(rows, "test/episode_length/size") == [1, 1]
    assert column(rows, "test/episode_score/size") == [1, 1]
    assert column(rows, "test/episode_score/std") == [0, 0]  # one test episode
    for row in rows:
        assert float(row["train/seconds"]) > 0 and float(row["train/steps_per_second"]) > 0
        for prefix in ("train/episode_score", "test/episode_score"):
            low, mean, high = (float(row[f"{prefix}/{name}"]) for name in ("min", "mean", "max"))
            assert -200 * 16.3 <= low <= mean <= high <= 0  # Pendulum's rewards lie in [-16.3, 0]
        assert abs(float(row["train/action/mean"])) < 0.2
        assert abs(float(row["train/action/std"]) - 1) < 0.1  # N(0, 1), unclipped
    assert column(rows, "train/seconds")[1] > column(rows, "train/seconds")[0]

    assert checkpoint_names(path) == ["step_1000.pt", "step_2000.pt"]
    assert checkpoint.available_steps(path) == [1000, 2000]
    state = checkpoint.load(os.path.join(path, "checkpoints", "step_2000.pt"))
    assert state["trainer"]["steps"] == 2000 and state["trainer"]["epochs"] == 2
    assert set(state) >= {"agent", "trainer", "rng", "env", "test_env", "logger"}


def test_control_suite_end_to_end(capsys):
    agent = "tonic_trl.agents.UniformRandom()"
    run_ok(capsys, argv(agent=agent, env=CARTPOLE))
    path = os.path.join("cartpole-balance", "UniformRandom", "0")
    assert read_config(path)["resolved"]["environment_name"] == "cartpole-balance"
    header, rows = read_log_with_header(path)
    assert set(header) == expected_columns()
    assert column(rows, "train/steps") == [1000, 2000]
    assert column(rows, "train/epochs") == [1, 2]
    assert column(rows, "train/episodes") == [1, 2]  # cartpole episodes last 1000 steps
    assert column(rows, "train/episode_length/mean") == [1000, 1000]
    assert column(rows, "test/episode_length/mean") == [1000, 1000]
    assert column(rows, "train/action/size") == [1000, 1000]
    for row in rows:
        assert -1 <= float(row["train/action/min"]) <= float(row["train/action/max"]) <= 1
        assert 0 <= float(row["test/episode_score/mean"]) <= 1000  # rewards in [0, 1]
    assert checkpoint_names(path) == ["step_1000.pt", "step_2000.pt"]


def test_sequential_workers(capsys):
    run_ok(capsys, argv(parallel=1, sequential=2))
    path = os.path.join("Pendulum-v1", "NormalRandom-1x2", "0")
    config = read_config(path)
    assert config["resolved"]["name"] == "NormalRandom-1x2"
    assert config["sequential"] == 2 and config["resolved"]["sequential"] == 2
    rows = read_log(path)
    assert column(rows, "train/steps") == [1000, 2000]
    assert column(rows, "train/worker_steps") == [500, 1000]
    assert column(rows, "train/action/size") == [500, 500]  # steps per epoch / workers
    assert column(rows, "train/episodes") == [4, 10]  # 2 workers x 500 steps, then x 1000
    assert column(rows, "train/episode_length/mean") == [200, 200]
    assert column(rows, "test/episode_length/mean") == [200, 200]
    assert checkpoint_names(path) == ["step_1000.pt", "step_2000.pt"]
    state = checkpoint.load(os.path.join(path, "checkpoints", "step_2000.pt"))
    assert len(state["trainer"]["scores"]) == 2


def test_explicit_name_and_environment_name(capsys):
    run_ok(capsys, argv(name="mine", environment_name="pendulum", seed=3,
                        trainer_=trainer(steps=1000, replace_checkpoint=True)))
    path = os.path.join("pendulum", "mine", "3")
    assert read_config(path)["resolved"]["seed"] == 3
    assert checkpoint_names(path) == ["step_1000.pt"]


def test_replace_checkpoint_keeps_only_the_last(capsys):
    run_ok(capsys, argv(trainer_=trainer(steps=2000, save_steps=500, replace_checkpoint=True)))
    assert checkpoint_names(os.path.join("Pendulum-v1", "NormalRandom", "0")) == ["step_2000.pt"]


# ---------------------------------------------------------------------------
# 2. Determinism and seeds


def test_same_seed_same_log_and_seed_sweep(capsys, tmp_path, monkeypatch):
    for seed in (0, 1):
        run_ok(capsys, argv(seed=seed))
    first_path = os.path.join("Pendulum-v1", "NormalRandom", "0")
    with open(os.path.join(first_path, "log.csv"), "rb") as file:
        first_bytes = file.read()
    run_ok(capsys, argv(seed=2))
    # A sweep writes one folder per seed and never touches another seed's run.
    assert sorted(os.listdir(os.path.join("Pendulum-v1", "NormalRandom"))) == ["0", "1", "2"]
    with open(os.path.join(first_path, "log.csv"), "rb") as file:
        assert file.read() == first_bytes
    for seed in (0, 1, 2):
        assert read_config(os.path.join("Pendulum-v1", "NormalRandom", str(seed)))["seed"] == seed

    (tmp_path / "again").mkdir()
    monkeypatch.chdir(tmp_path / "again")
    run_ok(capsys, argv(seed=0))
    header, again = read_log_with_header(first_path)
    first = read_log(os.path.join(tmp_path, first_path))
    assert without_time(again) == without_time(first)  # exact strings, time columns excluded
    assert set(header) - TIME_COLUMNS and TIME_COLUMNS <= set(header)

    other = read_log(os.path.join(tmp_path, "Pendulum-v1", "NormalRandom", "1"))
    for key in ("train/episode_score/mean", "test/episode_score/mean", "train/action/mean"):
        assert column(other, key) != column(first, key), key
    third = read_log(os.path.join(tmp_path, "Pendulum-v1", "NormalRandom", "2"))
    assert column(third, "test/episode_score/mean") != column(other, "test/episode_score/mean")


# ---------------------------------------------------------------------------
# 3. Exact resume


def compare_final_checkpoints(full_path, resumed_path, step):
    full = checkpoint.load(os.path.join(full_path, "checkpoints", f"step_{step}.pt"))
    resumed = checkpoint.load(os.path.join(resumed_path, "checkpoints", f"step_{step}.pt"))
    assert_same(full["agent"], resumed["agent"], "agent")
    assert_same(full["env"], resumed["env"], "env")
    assert_same(full["test_env"], resumed["test_env"], "test_env")
    assert_same(full["rng"], resumed["rng"], "rng")
    for key in ("seconds", "epoch_seconds"):
        full["trainer"].pop(key), resumed["trainer"].pop(key)
    assert_same(full["trainer"], resumed["trainer"], "trainer")


@pytest.mark.parametrize("agent, checkpoint_flag", [(OU, None), (NORMAL, "1500")])
def test_exact_resume(capsys, agent, checkpoint_flag):
    long = trainer(steps=3000, epoch_steps=1000, save_steps=1500)
    short = trainer(steps=1500, epoch_steps=1000, save_steps=1500)  # stops mid-epoch
    run_ok(capsys, argv(agent=agent, trainer_=long, name="full"))
    run_ok(capsys, argv(agent=agent, trainer_=short, name="part"))
    full_path, part_path = (os.path.join("Pendulum-v1", run_name, "0") for run_name in ("full", "part"))
    assert checkpoint_names(part_path) == ["step_1500.pt"]
    assert column(read_log(part_path), "train/steps") == [1000, 1500]  # its final partial epoch, which
    # the resume drops: it goes on with that epoch

    out = run_ok(capsys, ["--path", part_path, "--trainer", long]
                 + ([] if checkpoint_flag is None else ["--checkpoint", checkpoint_flag]))
    assert "Resuming" in out
    full_header, full_rows = read_log_with_header(full_path)
    part_header, part_rows = read_log_with_header(part_path)
    assert part_header == full_header  # one header: log.csv was appended to
    assert len(full_rows) == 3
    assert without_time(part_rows) == without_time(full_rows)
    assert column(part_rows, "train/steps") == [1000, 2000, 3000]
    # The resumed run continued its clock instead of restarting it.
    assert column(part_rows, "train/seconds")[1] > column(part_rows, "train/seconds")[0]
    assert checkpoint_names(part_path) == checkpoint_names(full_path) == ["step_1500.pt", "step_3000.pt"]
    compare_final_checkpoints(full_path, part_path, 3000)
    if agent == OU:  # the OU state is part of what must match
        state = checkpoint.load(os.path.join(part_path, "checkpoints", "step_3000.pt"))["agent"]
        assert state["policy"]["actions"] is not None

    config = read_config(part_path)
    assert config["resolved"]["name"] == "part" and config["trainer"] == short  # the original run's
    assert len(config["resumes"]) == 1
    assert config["resumes"][0]["checkpoint"].endswith("step_1500.pt")


def test_resume_from_an_older_checkpoint(capsys):
    """--checkpoint 1000 in a run that went on to 2000 resumes from step 1000, not the last."""
    long = trainer(steps=3000, epoch_steps=1000, save_steps=1000)
    run_ok(capsys, argv(agent=OU, trainer_=long, name="full"))
    run_ok(capsys, argv(agent=OU, trainer_=trainer(steps=2000), name="part"))
    part_path = os.path.join("Pendulum-v1", "part", "0")
    run_ok(capsys, ["--path", part_path, "--trainer", long, "--checkpoint", "1000"])
    full_rows = read_log(os.path.join("Pendulum-v1", "full", "0"))
    part_rows = read_log(part_path)
    # The row past the checkpoint (2000) is dropped, then written again by the resume.
    assert column(part_rows, "train/steps") == [1000, 2000, 3000]
    assert without_time(part_rows) == without_time(full_rows)
    compare_final_checkpoints(os.path.join("Pendulum-v1", "full", "0"), part_path, 3000)


def test_resume_with_checkpoint_none_starts_a_new_run_in_a_new_folder(capsys, run_copy):
    """--checkpoint none loads no weights: with a name of its own it trains from scratch."""
    run_ok(capsys, ["--path", run_copy, "--checkpoint", "none", "--name", "fresh"])
    path = os.path.join("Pendulum-v1", "fresh", "0")
    rows = read_log(path)
    assert column(rows, "train/steps") == [1000, 2000]
    original = read_log(run_copy)
    assert without_time(rows) == without_time(original)  # same config, same seed


# ---------------------------------------------------------------------------
# 4. wandb offline


def test_wandb_offline(capsys, tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    for variable in ("WANDB_DIR", "WANDB_CACHE_DIR", "WANDB_CONFIG_DIR", "WANDB_DATA_DIR",
                     "WANDB_ARTIFACT_DIR"):
        folder = tmp_path / variable.lower()
        folder.mkdir()
        monkeypatch.setenv(variable, str(folder))
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    run_ok(capsys, argv(trainer_=trainer(steps=1000), wandb=None) + ["--wandb"])
    path = os.path.join("Pendulum-v1", "NormalRandom", "0")
    rows = read_log(path)
    assert column(rows, "train/steps") == [1000]
    runs = glob.glob(os.path.join(path, "wandb", "offline-run-*"))
    assert len(runs) == 1, "no offline wandb run folder in the run folder"
    assert glob.glob(os.path.join(runs[0], "*.wandb")), "the offline run holds no data file"


# ---------------------------------------------------------------------------
# 5. Hooks


def test_hook_adds_a_column(capsys):
    hook = "trainer.register_hook('epoch_end', lambda trainer: {'custom/metric': 42.0})"
    run_ok(capsys, argv(before_training=hook))
    header, rows = read_log_with_header(os.path.join("Pendulum-v1", "NormalRandom", "0"))
    assert "custom/metric" in header
    assert column(rows, "custom/metric") == [42.0, 42.0]


def test_hook_stops_training_with_a_final_checkpoint(capsys):
    hook = ("trainer.register_hook('after_collect', "
            "lambda trainer, **data: trainer.stop() if trainer.steps >= 1000 else None)")
    run_ok(capsys, argv(trainer_=trainer(steps=5000, epoch_steps=500, save_steps=5000),
                        before_training=hook))
    path = os.path.join("Pendulum-v1", "NormalRandom", "0")
    assert checkpoint_names(path) == ["step_1000.pt"]
    rows = read_log(path)
    assert column(rows, "train/steps") == [500, 1000]
    assert checkpoint.load(os.path.join(path, "checkpoints", "step_1000.pt"))["trainer"]["steps"] == 1000


@pytest.mark.parametrize("final_epoch, steps, epoch_steps", [
    (False, [1000, 2000], [1000, 1000]), (True, [1000, 2000, 2500], [1000, 1000, 500])])
def test_final_partial_epoch_is_logged_on_request(capsys, final_epoch, steps, epoch_steps):
    """A run ending inside an epoch (2,500 steps, epochs of 1,000) logs that part as a last row
    only with final_epoch=True, tested like any epoch."""
    run_ok(capsys, argv(trainer_=trainer(steps=2500, epoch_steps=1000, save_steps=5000, final_epoch=final_epoch)))
    rows = read_log(os.path.join("Pendulum-v1", "NormalRandom", "0"))
    assert column(rows, "train/steps") == steps
    assert column(rows, "train/epoch_steps") == epoch_steps
    assert column(rows, "test/episode_score/size") == [1.0] * len(steps)


def test_unknown_hook_point():
    with pytest.raises(ValueError, match="nope"):
        Trainer().register_hook("nope", lambda trainer: None)


def test_unknown_hook_point_from_the_command_line(capsys):
    code, _, err = run(capsys, argv(before_training="trainer.register_hook('nope', print)"))
    assert_one_line_error(code, err, "--before_training", "ValueError", "nope")


def test_hooks_from_python(tmp_path):
    """The Trainer API without train.py: every hook point, with its data."""
    from tonic_trl.agents import NormalRandom
    from tonic_trl.envs import Gym, distribute
    from tonic_trl.logger import Logger

    environment, test_environment = distribute(lambda: Gym("Pendulum-v1")), Gym("Pendulum-v1")
    environment.set_seed(0)
    test_environment.set_seed(1)
    agent = NormalRandom()
    agent.initialize(environment.observation_spec, environment.action_spec, seed=0)
    logger = Logger(tmp_path / "python_run", show_table=False)
    loop = Trainer(steps=1000, epoch_steps=500, save_steps=1000, test_episodes=1, show_progress=False)
    loop.initialize(agent, environment, test_environment, logger)
    calls = []
    loop.register_hook("after_collect", lambda trainer, batch: calls.append(("after_collect", batch.numel())))
    loop.register_hook("after_update", lambda trainer, metrics: calls.append(("after_update", metrics)))
    loop.register_hook("epoch_end", lambda trainer: calls.append(("epoch_end", trainer.steps)))
    loop.register_hook("checkpoint", lambda trainer, path: calls.append(("checkpoint", os.path.isfile(path))))
    try:
        loop.run()
    finally:
        logger.close()
        environment.close()
        test_environment.close()
    assert [call for call in calls if call[0] == "after_collect"] == [("after_collect", 50)] * 20
    assert len([call for call in calls if call[0] == "after_update"]) == 20
    assert [call for call in calls if call[0] == "epoch_end"] == [("epoch_end", 500), ("epoch_end", 1000)]
    assert calls[-1] == ("checkpoint", True)
    rows = read_log(tmp_path / "python_run")
    assert column(rows, "train/steps") == [500, 1000]


# ---------------------------------------------------------------------------
# 6. Bad inputs: one line on stderr, exit code 2, no traceback


@pytest.mark.parametrize("arguments, parts", [
    (argv(agent="tonic_trl.agents.NormalRandom("), ["--agent", "'tonic_trl.agents.NormalRandom('",
                                                    "SyntaxError"]),
    (argv(agent="NormalRandom()"), ["--agent", "'NormalRandom()'", "NameError"]),
    (argv(agent="tonic_trl.agents.Nope()"), ["--agent", "tonic_trl.agents.Nope()", "Nope"]),
    (argv(env="tonic_trl.envs.Gym('NoSuchEnv-v0')"), ["--environment", "NoSuchEnv-v0"]),
    (argv(env="tonic_trl.envs.ControlSuite('cartpole-nope')"), ["--environment", "nope"]),
    (argv(env=PENDULUM, test_environment="tonic_trl.envs.Gym('Nope-v1')"), ["--test_environment", "Nope-v1"]),
    (argv(trainer_="tonic_trl.Trainer(stepz=10)"), ["--trainer", "stepz"]),
    (argv(header="import no_such_module_here"), ["--header", "no_such_module_here"]),
    (argv(before_training="1 / 0"), ["--before_training", "ZeroDivisionError"]),
    (argv(agent="42"), ["--agent", "int", "not a tonic_trl agent"]),
    (argv(agent=PENDULUM), ["--agent", "not a tonic_trl agent"]),
    (argv(agent=None), ["no agent"]),
    (argv(env=None), ["no environment"]),
    (argv(parallel=0), ["parallel"]),
    (argv(device="banana"), ["--device", "unknown device 'banana'"]),
    (argv(device="meta"), ["--device meta", "not a device to train on"]),
    pytest.param(argv(device="cuda"), ["--device", "'cuda'", "no CUDA device"],
                 marks=pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")),
    pytest.param(argv(agent="tonic_trl.agents.NormalRandom(device='cuda:1')"), ["--agent", "'cuda:1'"],
                 marks=pytest.mark.skipif(torch.cuda.device_count() > 1, reason="this machine has cuda:1")),
    (argv(trainer_="tonic_trl.Trainer(device='meta')"), ["the trainer's device is meta, the agent's cpu"]),
])
def test_bad_arguments(capsys, arguments, parts):
    code, _, err = run(capsys, arguments)
    assert_one_line_error(code, err, *parts)
    assert not os.path.exists(os.path.join("Pendulum-v1", "NormalRandom", "0", "log.csv"))


def test_path_without_config(capsys, tmp_path):
    (tmp_path / "empty").mkdir()
    code, _, err = run(capsys, ["--path", "empty"])
    assert_one_line_error(code, err, "empty", "config.yaml")
    code, _, err = run(capsys, ["--path", "does/not/exist"])
    assert_one_line_error(code, err, "does/not/exist", "config.yaml")


def test_path_with_a_broken_config(capsys, run_copy):
    with open(os.path.join(run_copy, "config.yaml"), "w") as file:
        file.write("agent: [unclosed\n  : : :\n")
    before = log_bytes(run_copy)
    code, _, err = run(capsys, ["--path", run_copy])
    assert_one_line_error(code, err, os.path.join(run_copy, "config.yaml"), "is not valid YAML (line 2, column")
    assert log_bytes(run_copy) == before
    with open(os.path.join(run_copy, "config.yaml"), "w") as file:
        file.write("- a list\n- not a config\n")
    code, _, err = run(capsys, ["--path", run_copy])
    assert_one_line_error(code, err, "config.yaml holds a list, not a tonic_trl run config")


@pytest.mark.parametrize("flags", [["--wandb"], ["--wandb", "offline"]])
def test_wandb_without_the_wandb_package(capsys, monkeypatch, flags):
    monkeypatch.setitem(sys.modules, "wandb", None)  # `import wandb` raises ImportError
    code, _, err = run(capsys, argv() + flags)
    assert_one_line_error(code, err, "--wandb needs the wandb package", "pip install")
    assert not os.path.exists("Pendulum-v1")


def test_wandb_flags_without_wandb(capsys):
    code, _, err = run(capsys, argv(wandb_group="sweep"))
    assert_one_line_error(code, err, "--wandb_group is for W&B runs", "add --wandb")


def test_a_run_that_another_process_trains_is_refused(capsys, run_copy):
    from tonic_trl.train import run_lock
    before = log_bytes(run_copy)
    with run_lock(run_copy):  # as a process training it holds it
        code, _, err = run(capsys, ["--path", run_copy, "--trainer", trainer(steps=3000)])
        assert_one_line_error(code, err, f"{run_copy} is being trained by another process (process {os.getpid()}")
    assert log_bytes(run_copy) == before
    run_ok(capsys, ["--path", run_copy, "--trainer", trainer(steps=3000)])  # released: it resumes
    assert column(read_log(run_copy), "train/steps") == [1000, 2000, 3000]


def log_bytes(path):
    with open(os.path.join(path, "log.csv"), "rb") as file:
        return file.read()


@pytest.mark.parametrize("step, parts", [
    ("1234", ["1234", "available: 1000, 2000"]),
    ("abc", ["'abc'", "last"]),
])
def test_missing_checkpoint_step(capsys, run_copy, step, parts):
    before = log_bytes(run_copy)
    code, _, err = run(capsys, ["--path", run_copy, "--checkpoint", step])
    assert_one_line_error(code, err, *parts)
    assert log_bytes(run_copy) == before


def test_path_without_checkpoints(capsys, run_copy):
    shutil.rmtree(os.path.join(run_copy, "checkpoints"))
    code, _, err = run(capsys, ["--path", run_copy])
    assert_one_line_error(code, err, "no checkpoint")


def damage_checkpoint(path, damage):
    """Damages a checkpoint file as a crash, a disk or a user could."""
    with open(path, "rb") as file:
        data = file.read()
    if damage in ("garbage", "truncated", "empty"):
        damaged = {"garbage": b"this is not a checkpoint\x00\xff" * 10, "truncated": data[:len(data) // 2],
                   "empty": b""}[damage]
        with open(path, "wb") as file:
            file.write(damaged)
        return
    state = torch.load(path, weights_only=True)
    if damage == "newer version":
        state["tonic_trl"] = "99.0.0"
    elif damage == "another agent":
        state["agent_class"] = "TD3"
    elif damage == "another agent's state":  # the same class name, a state that does not fit
        state["agent"] = {"actor": {"weight": torch.zeros(3)}}
    torch.save(state, path)


DAMAGES = {"garbage": "corrupt", "truncated": "corrupt", "empty": "corrupt",
           "newer version": "written by tonic_trl 99.0.0, newer than this tonic_trl",
           "another agent": "is from another agent (TD3, not NormalRandom)",
           "another agent's state": "does not fit this agent"}


@pytest.mark.parametrize("damage", DAMAGES)
def test_a_broken_last_checkpoint_falls_back_to_the_one_before(capsys, run_copy, damage):
    file_path = os.path.join(run_copy, "checkpoints", "step_2000.pt")
    damage_checkpoint(file_path, damage)
    before = read_log(run_copy)
    code, out, err = run(capsys, ["--path", run_copy])
    assert code == 0, err
    warnings = [line for line in out.splitlines() if line.startswith("Warning")]
    assert len(warnings) == 1, out
    for part in (file_path, DAMAGES[damage], "falling back", os.path.join(run_copy, "checkpoints", "step_1000.pt")):
        assert part in warnings[0], (part, warnings[0])
    assert "Traceback" not in out + err
    # Step 1000 on again, exactly: the same rows as the run before its checkpoint broke.
    assert without_time(read_log(run_copy)) == without_time(before)
    assert read_config(run_copy)["resumes"][0]["checkpoint"].endswith("step_1000.pt")
    assert checkpoint.load(file_path)["trainer"]["steps"] == 2000  # written again, intact


@pytest.mark.parametrize("damage", DAMAGES)
def test_a_broken_checkpoint_asked_for_by_step_gives_one_line(capsys, run_copy, damage):
    file_path = os.path.join(run_copy, "checkpoints", "step_2000.pt")
    damage_checkpoint(file_path, damage)
    before, config_before = log_bytes(run_copy), read_config(run_copy)
    code, _, err = run(capsys, ["--path", run_copy, "--trainer", trainer(steps=3000), "--checkpoint", "2000"])
    assert_one_line_error(code, err, file_path, DAMAGES[damage])
    assert log_bytes(run_copy) == before
    assert read_config(run_copy) == config_before  # no resume recorded
    assert checkpoint_names(run_copy) == ["step_1000.pt", "step_2000.pt"]


def test_no_usable_checkpoint_gives_one_line(capsys, run_copy):
    for step, damage in ((1000, "truncated"), (2000, "newer version")):
        damage_checkpoint(os.path.join(run_copy, "checkpoints", f"step_{step}.pt"), damage)
    before = log_bytes(run_copy)
    code, _, err = run(capsys, ["--path", run_copy, "--trainer", trainer(steps=3000)])
    assert_one_line_error(code, err, "no usable checkpoint in", os.path.join(run_copy, "checkpoints"),
                          "step_2000.pt", "newer than", "1 older one")
    assert log_bytes(run_copy) == before


KILL_DURING_SAVE = """
import os, signal
_fsync = os.fsync
def fsync(fd):  # kill -9 halfway through writing the step-2000 checkpoint
    if "step_2000" in os.readlink(f"/proc/self/fd/{fd}"):
        os.ftruncate(fd, os.fstat(fd).st_size // 2)
        os.kill(os.getpid(), signal.SIGKILL)
    _fsync(fd)
os.fsync = fsync
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/fd")
def test_kill_during_a_checkpoint_save_resumes_from_the_one_before(capsys, finished_run, tmp_path):
    """A process killed (SIGKILL) while writing step_2000.pt: only a temporary file is left, which
    the resume removes with one line, and the run goes on from step 1000 exactly."""
    killed = subprocess.run([sys.executable, "-m", "tonic_trl.train", *argv(before_training=KILL_DURING_SAVE)],
                            cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert killed.returncode == -9, killed.stderr
    path = os.path.join("Pendulum-v1", "NormalRandom", "0")
    assert checkpoint.available_steps(path) == [1000]
    (temporary,) = checkpoint.half_written(path)
    assert os.path.basename(temporary).startswith(".tmp-") and temporary.endswith("step_2000.pt")
    assert column(read_log(path), "train/steps") == [1000, 2000]  # the row came before the save
    out = run_ok(capsys, ["--path", path])
    warnings = [line for line in out.splitlines() if line.startswith("Warning")]
    assert len(warnings) == 1 and temporary in warnings[0] and "killed while saving" in warnings[0], out
    assert not checkpoint.half_written(path)
    assert without_time(read_log(path)) == without_time(read_log(finished_run))
    assert checkpoint_names(path) == ["step_1000.pt", "step_2000.pt"]


def test_checkpoints_record_the_version_and_the_agent(finished_run):
    state = checkpoint.load(os.path.join(finished_run, "checkpoints", "step_2000.pt"))
    assert state["tonic_trl"] == tonic_trl.__version__ and state["agent_class"] == "NormalRandom"
    assert checkpoint.release("0.10.2rc1") == (0, 10, 2) > checkpoint.release("0.9")


def test_same_command_twice_is_refused(capsys):
    arguments = argv(trainer_=trainer(steps=1000))
    run_ok(capsys, arguments)
    path = os.path.join("Pendulum-v1", "NormalRandom", "0")
    before, config_before = log_bytes(path), read_config(path)
    stamp = os.stat(os.path.join(path, "checkpoints", "step_1000.pt")).st_mtime_ns
    code, _, err = run(capsys, arguments)
    assert_one_line_error(code, err, path, "already", "--path")
    assert log_bytes(path) == before
    assert read_config(path) == config_before
    assert os.stat(os.path.join(path, "checkpoints", "step_1000.pt")).st_mtime_ns == stamp
    assert checkpoint_names(path) == ["step_1000.pt"]


def test_module_entry_point(tmp_path):
    """`python -m tonic_trl.train` trains, and a bad input gives one line and no traceback."""
    environment = {**os.environ, "PYTHONUNBUFFERED": "1"}
    good = subprocess.run([sys.executable, "-m", "tonic_trl.train", *argv(trainer_=trainer(steps=1000))],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120, env=environment)
    assert good.returncode == 0, good.stderr
    path = tmp_path / "Pendulum-v1" / "NormalRandom" / "0"
    assert (path / "checkpoints" / "step_1000.pt").is_file()
    assert column(read_log(path), "train/steps") == [1000]
    assert "tonic_trl.train" in read_config(path)["resolved"]["command"]

    bad = subprocess.run([sys.executable, "-m", "tonic_trl.train", *argv(env="tonic_trl.envs.Gym('Nope-v0')")],
                         cwd=tmp_path, capture_output=True, text=True, timeout=120, env=environment)
    assert_one_line_error(bad.returncode, bad.stderr, "Nope-v0")


# ---------------------------------------------------------------------------
# 7. NaN actions and losses stop training after a last checkpoint


NAN_HEADER = '''
import torch
from tensordict.nn import TensorDictModuleBase

class Actions(TensorDictModuleBase):
    """Zero actions, then NaN from call `nan_after` on (None: never)."""
    in_keys, out_keys = ["observation"], ["action"]

    def __init__(self, size, nan_after):
        super().__init__()
        self.size, self.nan_after, self.calls = size, nan_after, 0

    def forward(self, tensordict):
        self.calls += 1
        nan = self.nan_after is not None and self.calls > self.nan_after
        tensordict.set("action", torch.full((*tensordict.batch_size, self.size), float("nan") if nan else 0.0))
        return tensordict

class NanAgent(tonic_trl.agents.Agent):
    def __init__(self, train_after=None, test_after=None, loss_at=None):
        self.train_after, self.test_after, self.loss_at = train_after, test_after, loss_at

    def initialize(self, observation_spec, action_spec, seed=None):
        self.policy = Actions(action_spec.shape[-1], self.train_after)
        self.test_policy = Actions(action_spec.shape[-1], self.test_after)

    def update(self, batch, steps):
        bad = self.loss_at is not None and steps >= self.loss_at
        return {"actor/loss": float("nan") if bad else 1.0}
'''


def last_checkpoint_of(message):
    path = message.split("last checkpoint: ")[1].strip()
    assert os.path.isfile(path), path
    return path, checkpoint.load(path)


def test_nan_action_stops_training(capsys):
    code, _, err = run(capsys, argv(agent="NanAgent(train_after=620)", header=NAN_HEADER,
                                    trainer_=trainer(steps=3000, epoch_steps=500, save_steps=5000)))
    message = assert_one_line_error(code, err, "'action'", "step 600", "last checkpoint")
    path, state = last_checkpoint_of(message)
    assert os.path.basename(path) == "step_600.pt"
    assert state["trainer"]["steps"] == 600
    rows = read_log(os.path.join("Pendulum-v1", "NanAgent", "0"))
    assert column(rows, "train/steps") == [500]


def test_nan_test_action_stops_training(capsys):
    code, _, err = run(capsys, argv(agent="NanAgent(test_after=10)", header=NAN_HEADER,
                                    trainer_=trainer(steps=3000, epoch_steps=500, save_steps=5000)))
    message = assert_one_line_error(code, err, "'test/action'", "step 500", "last checkpoint")
    path, _ = last_checkpoint_of(message)
    assert os.path.basename(path) == "step_500.pt"


def test_nan_loss_stops_training(capsys):
    code, _, err = run(capsys, argv(agent="NanAgent(loss_at=1000)", header=NAN_HEADER,
                                    trainer_=trainer(steps=3000, epoch_steps=500, save_steps=5000)))
    message = assert_one_line_error(code, err, "'actor/loss'", "step 1000", "last checkpoint")
    path, state = last_checkpoint_of(message)
    assert os.path.basename(path) == "step_1000.pt" and state["trainer"]["steps"] == 1000
    rows = read_log(os.path.join("Pendulum-v1", "NanAgent", "0"))
    assert column(rows, "actor/loss") == [1.0]


def test_nan_loss_from_the_python_api():
    with pytest.raises(TrainingError, match=r"'actor/loss' at step 500"):
        train(header=NAN_HEADER, agent="NanAgent(loss_at=500)", environment=PENDULUM,
              trainer=trainer(steps=3000, epoch_steps=1000, save_steps=5000))
    assert checkpoint_names(os.path.join("Pendulum-v1", "NanAgent", "0")) == ["step_500.pt"]


# ---------------------------------------------------------------------------
# 8. Safe checkpoint loading


class Payload:
    """Unpickling this would create a file: a stand-in for arbitrary code in a checkpoint."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_checkpoint_load_never_runs_code(tmp_path):
    marker = tmp_path / "code_ran"
    file_path = tmp_path / "step_1.pt"
    torch.save({"format": checkpoint.FORMAT, "agent": Payload(str(marker))}, file_path)
    with pytest.raises(checkpoint.CheckpointError, match="step_1.pt"):
        checkpoint.load(str(file_path))
    assert not marker.exists()
    # A plain pickled object is refused as well.
    torch.save({"format": checkpoint.FORMAT, "agent": Trainer(steps=10)}, file_path)
    with pytest.raises(checkpoint.CheckpointError):
        checkpoint.load(str(file_path))


def test_checkpoint_load_checks_the_format(tmp_path):
    with pytest.raises(checkpoint.CheckpointError, match="does not exist"):
        checkpoint.load(str(tmp_path / "missing.pt"))
    torch.save({"weights": torch.zeros(2)}, tmp_path / "other.pt")
    with pytest.raises(checkpoint.CheckpointError, match="not a tonic_trl checkpoint"):
        checkpoint.load(str(tmp_path / "other.pt"))
    torch.save([1, 2, 3], tmp_path / "list.pt")
    with pytest.raises(checkpoint.CheckpointError):
        checkpoint.load(str(tmp_path / "list.pt"))
    state = {"format": checkpoint.FORMAT, "agent": {"w": torch.arange(3)}, "trainer": {"steps": 5}}
    checkpoint.save(state, str(tmp_path / "checkpoints" / "step_5.pt"))
    assert_same(checkpoint.load(str(tmp_path / "checkpoints" / "step_5.pt")),
                {**state, "tonic_trl": tonic_trl.__version__})
    assert checkpoint.available_steps(str(tmp_path)) == [5]
    assert not [name for name in os.listdir(tmp_path / "checkpoints") if name.startswith(".tmp")]


def test_malicious_checkpoint_from_the_command_line(capsys, run_copy, tmp_path):
    marker = tmp_path / "code_ran"
    torch.save({"format": checkpoint.FORMAT, "agent": Payload(str(marker))},
               os.path.join(run_copy, "checkpoints", "step_3000.pt"))
    code, _, err = run(capsys, ["--path", run_copy, "--checkpoint", "3000"])
    assert_one_line_error(code, err, "step_3000.pt")
    assert not marker.exists()
    code, out, err = run(capsys, ["--path", run_copy])  # the last one: skipped, with a warning
    assert code == 0 and "step_3000.pt" in out and "falling back" in out, out + err
    assert not marker.exists()
