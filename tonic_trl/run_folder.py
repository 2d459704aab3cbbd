"""A run folder as `train` starts, resumes and records it: the lock held while a process trains
it, the refusal of a second run in it, the choice of a checkpoint to resume from, and what
config.yaml records (the library versions, each resume). Torch loads only when a function
needs it (through `checkpoint`), so that importing this module is cheap."""

import contextlib
import os
import platform
import subprocess
import sys

from tonic_trl.cli import UserError, describe, read_config

SIMULATORS = ("mujoco", "dm-control", "pybullet")


@contextlib.contextmanager
def run_lock(run_path):
    """Holds an exclusive lock on the run folder (its `.lock` file) while a process trains
    it; a second process is refused with one line. The OS drops the lock when the holder
    dies, even on kill -9, so a stale lock never blocks a resume."""
    try:
        import fcntl
    except ImportError:  # no fcntl (Windows): no lock
        yield
        return
    os.makedirs(run_path, exist_ok=True)
    lock_file = os.path.join(run_path, ".lock")
    with open(lock_file, "a+") as file:
        try:
            fcntl.flock(file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            file.seek(0)
            holder = file.read().strip()
            raise UserError(f"{run_path} is being trained by another process{f' ({holder})' if holder else ''}: "
                            "wait for it to end or stop it") from None
        file.seek(0)
        file.truncate()
        file.write(f"process {os.getpid()} on {platform.node()}\n")
        file.flush()
        try:
            yield
        finally:
            file.truncate(0)
            fcntl.flock(file, fcntl.LOCK_UN)


def check_new_run_folder(run_path, restart):
    """Refuses a new run in a folder holding a run with checkpoints (the way on is --path);
    with `restart`, clears the files of a run that has none, so that it starts again."""
    from tonic_trl import checkpoint
    steps = checkpoint.available_steps(run_path)
    if steps:
        raise UserError(f"{run_path} already holds a run (checkpoints up to step {steps[-1]}): resume it with "
                        f"--path {run_path}, or pick another --name or --seed")
    if restart:
        from tonic_trl.logger import WANDB_RUN_FILE
        for name in ("log.csv", WANDB_RUN_FILE):  # a new W&B run too: the old one's steps are past
            with contextlib.suppress(FileNotFoundError):
                os.remove(os.path.join(run_path, name))


def remove_half_written(run_path):
    from tonic_trl import checkpoint
    from tonic_trl.logger import Logger
    for file in checkpoint.half_written(run_path):
        os.remove(file)
        Logger.warning(f"removed {file}, a checkpoint whose writing was interrupted (the run was killed "
                       "while saving it)")


def first_usable(candidates, agent, workers):
    """The first checkpoint among `candidates` (newest first) that loads into this agent and
    env layout; each one skipped gets a one-line warning naming it and why."""
    from tonic_trl import checkpoint
    from tonic_trl.logger import Logger
    problems = []
    for index, file in enumerate(candidates):
        try:
            state = checkpoint.load(file, agent_class=type(agent).__name__)
            saved = state.get("trainer", {}).get("scores")
            if saved is not None and len(saved) != workers:
                raise checkpoint.CheckpointError(f"checkpoint {file} has {len(saved)} workers, this run {workers}")
            try:  # a trial: run() loads it again, after the collector's first policy call
                agent.load_state_dict(state["agent"])
            except (KeyError, RuntimeError, ValueError, TypeError, IndexError) as error:
                raise checkpoint.CheckpointError(f"checkpoint {file} does not fit this agent: "
                                                 f"{describe(error)}") from None
        except checkpoint.CheckpointError as error:
            problems.append(str(error))
            if index + 1 < len(candidates):
                Logger.warning(f"{error}; falling back to the checkpoint before it, {candidates[index + 1]}")
            continue
        return file, state
    if len(problems) == 1:
        raise UserError(problems[0])
    raise UserError(f"no usable checkpoint in {os.path.dirname(candidates[0])}: {problems[0]} "
                    f"(and the {len(problems) - 1} older one(s) as well)")


def last_epoch_step(trainer_state):
    """The step of the last epoch a checkpoint's run logged: log rows after it are written again
    by the resume (a final partial epoch's row included, when the resume goes on past it)."""
    return trainer_state["steps"] - trainer_state.get("steps_in_epoch", 0)


def record_resume(run_path, checkpoint_file, command, device, inexact=None):
    """Appends this resume to config.yaml's `resumes`; an inexact one with `inexact_resume`: why."""
    import yaml

    from tonic_trl.files import atomic_write_text
    config_file = os.path.join(run_path, "config.yaml")
    config = read_config(config_file)
    resume = {"checkpoint": checkpoint_file, "device": device, "command": command or " ".join(sys.argv)}
    if inexact is not None:
        resume["inexact_resume"] = inexact
    config.setdefault("resumes", []).append(resume)
    atomic_write_text(config_file, yaml.safe_dump(config, sort_keys=True))


def versions():
    """The versions config.yaml records: python's, the libraries', the simulators' and the source's."""
    import importlib.metadata

    import gymnasium
    import tensordict
    import torch
    import torchrl

    import tonic_trl
    found = {"python": platform.python_version(), "torch": str(torch.__version__),
             "torchrl": str(torchrl.__version__), "tensordict": str(tensordict.__version__),
             "gymnasium": str(gymnasium.__version__), "tonic_trl": tonic_trl.__version__}
    for simulator in SIMULATORS:  # a simulator's release can change every trajectory's last bits
        try:
            found[simulator] = importlib.metadata.version(simulator)
        except importlib.metadata.PackageNotFoundError:
            pass
    commit = source_commit(os.path.dirname(tonic_trl.__file__))
    if commit:
        found["tonic_trl_commit"] = commit
    return found


def source_commit(folder):
    """The git commit of a source checkout, with "+changes" when its tree differs from it;
    None outside a git checkout (an installed wheel) or without git."""
    try:
        def git(*arguments):
            return subprocess.run(["git", "-C", folder, *arguments], capture_output=True, text=True,
                                  timeout=10, check=True).stdout.strip()
        git("ls-files", "--error-unmatch", "__init__.py")  # the package is tracked, not in some other repo
        commit = git("rev-parse", "HEAD")
        changed = git("status", "--porcelain", "--untracked-files=no", ".")
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("+changes" if changed else "")
