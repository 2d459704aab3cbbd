"""Runs CleanRL's Atari scripts (ppo_atari.py, dqn_atari.py) unmodified on gymnasium 1.x, on the CPU.

    python -m benchmark.peers.cleanrl_atari CLEANRL_SOURCE --script ppo_atari.py --log DIR -- SCRIPT_FLAGS...

CLEANRL_SOURCE is a folder holding CleanRL's `cleanrl/` scripts and its `cleanrl_utils/` package,
e.g. from `git -C <cleanrl repo> archive HEAD cleanrl cleanrl_utils | tar -x -C /tmp/cleanrl`. It
goes first on `sys.path`; nothing of it is copied or edited. SCRIPT_FLAGS are the script's own
(tyro's spelling), e.g. `--env-id BreakoutNoFrameskip-v4 --total-timesteps 1000000 --seed 1
--no-cuda`. The script then runs in this process (runpy), as `python cleanrl/ppo_atari.py` would.

The scripts were written for gymnasium 0.29 with tyro and tensorboard, none of which is
installed here. Before the script is imported, `install()` provides exactly what it uses:
- `tyro.cli(Args)`: the dataclass's fields from `--field-name VALUE` flags (and `--flag` /
  `--no-flag` for booleans), as tyro reads them;
- `torch.utils.tensorboard.SummaryWriter`: `add_scalar(tag, value, step)` appends
  `step,tag,value,seconds,cpu_seconds` rows to `DIR/scalars.csv` (flushed per row; the seconds
  since the writer was made, and the process's CPU time), `add_text` writes
  `DIR/<tag>.txt`; so `charts/episodic_return` rows are the training episodes' returns;
- gymnasium 1.x under 0.29's names: `gym.wrappers.GrayScaleObservation` is `GrayscaleObservation`,
  `gym.wrappers.FrameStack(env, n)` is `FrameStackObservation(env, n)`, and
  `gym.vector.SyncVectorEnv` resets a finished env in the same step and reports its last info
  as 0.29 did (`infos["final_info"]`: one dict or None per env), which is what the scripts read;
- the ALE ids (`BreakoutNoFrameskip-v4`, ...) registered from ale-py.
Nothing else changes: the scripts' networks, losses, schedules and wrappers run as published.
"""

import argparse
import csv
import dataclasses
import os
import runpy
import sys
import time
import types


def tyro_cli(cls, args=None):
    """The dataclass `cls` with the fields given as --field-name VALUE (or --flag / --no-flag for a
    bool; VALUE "None" is None), as tyro reads them for the scripts' plain annotations."""
    args = sys.argv[1:] if args is None else list(args)
    values, fields = {}, {field.name: field for field in dataclasses.fields(cls)}
    index = 0
    while index < len(args):
        flag = args[index]
        name = flag[2:].replace("-", "_") if flag.startswith("--") else None
        negated = name is not None and name.startswith("no_") and getattr(fields.get(name[3:]), "type", None) is bool
        field = fields.get(name[3:] if negated else name)
        if field is None:
            raise SystemExit(f"cleanrl_atari: {cls.__name__} has no flag {flag!r}")
        if field.type is bool and (negated or index + 1 == len(args) or args[index + 1].startswith("--")):
            values[field.name], index = not negated, index + 1
            continue
        if index + 1 == len(args):
            raise SystemExit(f"cleanrl_atari: {flag} needs a value")
        text = args[index + 1]
        if text == "None":
            values[field.name] = None
        elif field.type is bool:
            values[field.name] = text.lower() in ("1", "true", "yes")
        else:
            values[field.name] = field.type(text)
        index += 2
    return cls(**values)


class SummaryWriter:
    """tensorboard's SummaryWriter, as far as the scripts use it, writing CSV into `folder`."""

    folder = None  # set by install(): every writer writes there, wherever the script points it

    def __init__(self, log_dir=None, **kwargs):
        os.makedirs(self.folder, exist_ok=True)
        self.start = time.time()
        self.file = open(os.path.join(self.folder, "scalars.csv"), "w", newline="")
        self.rows = csv.writer(self.file)
        self.rows.writerow(["step", "tag", "value", "seconds", "cpu_seconds"])

    def add_scalar(self, tag, value, step):
        self.rows.writerow([int(step), tag, float(value), round(time.time() - self.start, 3),
                            round(time.process_time(), 3)])
        self.file.flush()

    def add_text(self, tag, text):
        with open(os.path.join(self.folder, tag.replace("/", "_") + ".txt"), "w") as file:
            file.write(text)

    def close(self):
        self.file.close()


def _same_step_vector_env(gym):
    """gymnasium 1.x's SyncVectorEnv, resetting in the same step and reporting infos as 0.29 did."""

    class SyncVectorEnv(gym.vector.SyncVectorEnv):
        def __init__(self, env_fns, **kwargs):
            super().__init__(env_fns, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP, **kwargs)

        def step(self, actions):
            observations, rewards, terminations, truncations, infos = super().step(actions)
            if "final_info" in infos:  # 1.x: a dict of per-env arrays, each masked by "_<key>"
                final, count = infos.pop("final_info"), len(terminations)
                infos.pop("final_obs", None)
                infos["final_info"] = [_env_info(final, index) if (terminations[index] or truncations[index])
                                       else None for index in range(count)]
            return observations, rewards, terminations, truncations, infos

    return SyncVectorEnv


def _env_info(infos, index):
    """Env `index`'s info dict out of a vector env's dict of masked arrays."""
    info = {}
    for key, value in infos.items():
        mask = infos.get(f"_{key}")  # (1.x marks the envs an entry holds a value for)
        if key.startswith("_") or (mask is not None and not mask[index]):
            continue
        info[key] = _env_info(value, index) if isinstance(value, dict) else value[index]
    return info


def install(folder):
    import ale_py
    import gymnasium as gym

    gym.register_envs(ale_py)
    sys.modules["tyro"] = types.SimpleNamespace(cli=tyro_cli)
    SummaryWriter.folder = os.path.abspath(folder)
    tensorboard = types.ModuleType("torch.utils.tensorboard")
    tensorboard.SummaryWriter = SummaryWriter
    sys.modules["torch.utils.tensorboard"] = tensorboard
    gym.wrappers.GrayScaleObservation = gym.wrappers.GrayscaleObservation
    gym.wrappers.FrameStack = lambda env, stack: gym.wrappers.FrameStackObservation(env, stack)
    gym.vector.SyncVectorEnv = _same_step_vector_env(gym)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    split = argv.index("--") if "--" in argv else len(argv)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", help="folder holding CleanRL's cleanrl/ and cleanrl_utils/")
    parser.add_argument("--script", default="ppo_atari.py", choices=["ppo_atari.py", "dqn_atari.py"])
    parser.add_argument("--log", required=True, help="folder of scalars.csv (the script's tensorboard scalars)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1, as tonic_trl's runs)")
    args = parser.parse_args(argv[:split])
    script = os.path.join(os.path.abspath(args.source), "cleanrl", args.script)
    if not os.path.isfile(script):
        raise SystemExit(f"cleanrl_atari: no {script} (see the module docstring for how to export it)")
    import torch
    torch.set_num_threads(args.threads)
    install(args.log)
    sys.path.insert(0, os.path.abspath(args.source))
    sys.argv = [script, *argv[split + 1:]]
    runpy.run_path(script, run_name="__main__")


if __name__ == "__main__":
    main()
