"""Checkpoint files: `checkpoints/step_<N>.pt`, written atomically, loaded without running code."""

import os
import re

import torch

from tonic_trl.files import atomic_torch_save

FORMAT = 1
_NAME = re.compile(r"^step_(\d+)(\..*)?$")


class CheckpointError(Exception):
    """A checkpoint that can't be found or read; the message says which and why."""


def folder(run_path):
    return os.path.join(run_path, "checkpoints")


def available_steps(run_path):
    """Steps of the checkpoints saved in a run folder, sorted."""
    directory = folder(run_path)
    if not os.path.isdir(directory):
        return []
    steps = {int(match.group(1)) for match in map(_NAME.match, os.listdir(directory)) if match}
    return sorted(steps)


def path_for(run_path, step):
    return os.path.join(folder(run_path), f"step_{int(step)}.pt")


def find(run_path, checkpoint="last"):
    """The file of `checkpoint` ('last', 'none' or a step); None for 'none'."""
    if checkpoint in (None, "none"):
        return None
    steps = available_steps(run_path)
    if checkpoint == "last":
        if not steps:
            raise CheckpointError(f"no checkpoint in {folder(run_path)}")
        return path_for(run_path, steps[-1])
    try:
        step = int(checkpoint)
    except ValueError:
        raise CheckpointError(f"--checkpoint must be 'last', 'none' or a step, not {checkpoint!r}") from None
    if step not in steps:
        listed = ", ".join(map(str, steps)) or "none"
        raise CheckpointError(f"no checkpoint at step {step} in {folder(run_path)} (available: {listed})")
    return path_for(run_path, step)


def save(state, path, replace=False):
    """Writes `state` atomically; with `replace`, deletes the run's older step_* files after."""
    atomic_torch_save({"format": FORMAT, **state}, path)
    if replace:
        directory = os.path.dirname(path)
        for name in os.listdir(directory):
            if _NAME.match(name) and os.path.join(directory, name) != path:
                os.remove(os.path.join(directory, name))


def load(path):
    """Reads a checkpoint with `weights_only=True`: a file can hold data, never code."""
    if not os.path.isfile(path):
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:
        raise CheckpointError(f"checkpoint {path} is corrupt, truncated or not a safe tensor file "
                              f"({type(error).__name__})") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a tonic_trl checkpoint (format {FORMAT})")
    return state
