"""One `python -m tonic_trl.train` run per call, for the learning scripts: they run as files
(`python benchmark/learn_on_policy.py`), so they import it as `train_runs` from their folder."""

import os
import subprocess


def train(root, path, command, output):
    """Runs `command` in `root` on one thread, its output in `root`/`output`; a run whose
    folder `path` already has checkpoints is finished, and skipped."""
    if os.path.isdir(os.path.join(path, "checkpoints")):
        print(f"skip {path}: already trained", flush=True)
        return
    print("run", " ".join(command), flush=True)
    environment = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    with open(os.path.join(root, output), "w") as file:
        subprocess.run(command, cwd=root, env=environment, check=True, stdout=file, stderr=subprocess.STDOUT)
