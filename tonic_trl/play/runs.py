"""Run discovery: which run folder and which checkpoint play loads, with the run folders that
exist named in the error when the one asked for is not there."""

import os

from tonic_trl.cli import UserError, read_config


def run_folders(root, depth=3, limit=2000):
    """Folders holding a config.yaml under `root`, at most `depth` levels down."""
    found, visited = [], 0
    root = os.path.normpath(root)
    for current, directories, files in os.walk(root):
        visited += 1
        if "config.yaml" in files and current != root:
            found.append(os.path.normpath(current))
            directories[:] = []
            continue
        level = 0 if current == root else os.path.relpath(current, root).count(os.sep) + 1
        if level >= depth or visited > limit:
            directories[:] = []
        directories[:] = sorted(name for name in directories
                                if not name.startswith(".") and name != "checkpoints")
    return sorted(found)


def listing(paths, shown=8):
    """`paths` joined by commas, the first `shown` of them and how many more."""
    text = ", ".join(paths[:shown])
    return text + (f" and {len(paths) - shown} more" if len(paths) > shown else "")


def read_run(path):
    """The `resolved` part of a run's config.yaml; errors list the run folders that exist."""
    if not os.path.isdir(path):
        existing = os.path.dirname(os.path.normpath(path)) or "."
        while not os.path.isdir(existing):
            existing = os.path.dirname(existing) or "."
        runs = run_folders(existing)
        where = f"run folders under {existing}: {listing(runs)}" if runs \
            else f"there is no run folder under {os.path.abspath(existing)}"
        raise UserError(f"--path {path} does not exist; {where}")
    config_file = os.path.join(path, "config.yaml")
    if not os.path.isfile(config_file):
        runs = run_folders(path)
        inside = f"; run folders inside it: {listing(runs)}" if runs else ""
        raise UserError(f"--path {path} has no config.yaml: not a tonic_trl run folder{inside}")
    config = read_config(config_file)
    return config.get("resolved", config)


def find_checkpoint(path, name):
    """The checkpoint file `name` ('last' or a step) of the run at `path`."""
    from tonic_trl import checkpoint
    try:
        return checkpoint.find(path, name)
    except checkpoint.CheckpointError as problem:
        hint = "; play the untrained agent with --checkpoint none" if name == "last" else ""
        raise UserError(f"{problem}{hint}") from None

