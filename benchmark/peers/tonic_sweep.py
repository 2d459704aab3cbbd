"""Runs the original Tonic's seeds one at a time and ships only finished logs.

    python -m benchmark.peers.tonic_sweep TONIC_SOURCE --agents TRPO --environments InvertedDoublePendulum-v5 \\
        --steps 300000 --seeds 0-4 [--epoch_steps 20000] [--data benchmark/data] [--work /tmp/tonic_runs]

Every (environment, agent, seed) is Tonic's `train` with its default agent
(`tonic.torch.agents.<Agent>()`) and its default Trainer except the budget and, where given, the epoch length
(`tonic.Trainer(steps=STEPS, epoch_steps=EPOCH_STEPS, show_progress=False)`), on one torch thread, through
`benchmark/peers/tonic_v03.py`. It runs in `--work`/<env>/Tonic-<Agent>/<seed>/
(Tonic's own folder, with its checkpoints and its copy of train.py). Only when
the process exits 0 and its log reaches STEPS are `config.yaml` and then
`log.csv` copied to `--data`/<env>/Tonic-<Agent>/<seed>/, each by an atomic
rename; so a `log.csv` under `--data` always belongs to a finished run.

Rerunning the same command skips the seeds whose log is in `--data` and starts
the others from scratch (Tonic v0.3 cannot resume a run exactly: its step counter,
replay and optimizers restart), so a run killed at any point costs only itself.
"""

import argparse
import csv
import os
import re
import shlex
import shutil
import subprocess
import sys
import time

from benchmark.sweeping.inputs import parse_seeds

ADAPTER = os.path.join(os.path.dirname(os.path.abspath(__file__)), "tonic_v03.py")
AGENTS = ("A2C", "TRPO", "PPO", "DDPG", "D4PG", "TD3", "SAC", "MPO")
TONIC_EPOCH_STEPS = 20000  # tonic.Trainer's default


def builder(environment):
    """Tonic's builder snippet for a name: `Hopper-v5` -> Gym, `walker-walk` -> ControlSuite."""
    if re.search(r"BulletEnv-v\d+$", environment):
        return f"tonic.environments.Bullet({environment!r})"
    if re.search(r"-v\d+$", environment):
        return f"tonic.environments.Gym({environment!r})"
    if re.fullmatch(r"[a-z_]+-[a-z_0-9]+", environment):
        return f"tonic.environments.ControlSuite({environment!r})"
    raise SystemExit(f"Error: {environment!r} is neither a gym id (Name-vN) nor a Control Suite 'domain-task'")


def last_steps(log_path):
    """train/steps of the last row of a Tonic log.csv, or None."""
    try:
        with open(log_path, newline="") as file:
            rows = list(csv.DictReader(file))
        return float(rows[-1]["train/steps"]) if rows else None
    except (OSError, KeyError, ValueError):
        return None


def command(source, environment, agent, seed, steps, work, epoch_steps=TONIC_EPOCH_STEPS):
    return [sys.executable, ADAPTER, source, "--root", work, "--threads", "1", "--",
            "--header", "import tonic.torch", "--agent", f"tonic.torch.agents.{agent}()",
            "--environment", builder(environment),
            "--trainer", f"tonic.Trainer(steps=int({steps}), epoch_steps=int({epoch_steps}), show_progress=False)",
            "--seed", str(seed), "--name", f"Tonic-{agent}"]


def ship(run, final):
    """config.yaml, then log.csv (the completion marker), each copied then renamed into place."""
    os.makedirs(final, exist_ok=True)
    for name in ("config.yaml", "log.csv"):
        temporary = os.path.join(final, f".{name}.partial")
        shutil.copyfile(os.path.join(run, name), temporary)
        os.replace(temporary, os.path.join(final, name))


def run_one(source, environment, agent, seed, steps, data, work, epoch_steps=TONIC_EPOCH_STEPS):
    relative = os.path.join(environment, f"Tonic-{agent}", str(seed))
    final, run = os.path.join(data, relative), os.path.join(work, relative)
    done = last_steps(os.path.join(final, "log.csv"))
    if done is not None and done >= steps:
        print(f"skip  {relative} (finished: {done:.0f} steps)", flush=True)
        return True
    shutil.rmtree(run, ignore_errors=True)
    os.makedirs(run)
    arguments = command(source, environment, agent, seed, steps, work, epoch_steps)
    print(f"start {relative}: {shlex.join(arguments)}", flush=True)
    start = time.time()
    environment_variables = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    with open(os.path.join(run, "tonic.out"), "w") as output:
        code = subprocess.call(arguments, stdout=output, stderr=subprocess.STDOUT, env=environment_variables)
    reached = last_steps(os.path.join(run, "log.csv"))
    if code != 0 or reached is None or reached < steps:
        print(f"FAIL  {relative}: exit {code}, log at {reached} steps; see {run}/tonic.out", flush=True)
        return False
    ship(run, final)
    print(f"done  {relative} in {time.time() - start:.0f} s", flush=True)
    return True


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", help="folder holding Tonic's tonic/ package")
    parser.add_argument("--agents", nargs="+", required=True, choices=AGENTS)
    parser.add_argument("--environments", nargs="+", required=True)
    parser.add_argument("--seeds", nargs="+", default=["0-4"])
    parser.add_argument("--steps", type=int, required=True)
    parser.add_argument("--epoch_steps", type=int, default=TONIC_EPOCH_STEPS,
                        help="Tonic logs only at epoch ends, so STEPS must be a multiple of it")
    parser.add_argument("--data", default="benchmark/data")
    parser.add_argument("--work", default=os.path.join("benchmark", "runs", "tonic"))
    args = parser.parse_args(argv)
    source, data, work = (os.path.abspath(path) for path in (args.source, args.data, args.work))
    seeds = parse_seeds(args.seeds)
    if args.epoch_steps <= 0 or args.steps % args.epoch_steps:
        raise SystemExit(f"Error: --steps {args.steps} is not a multiple of --epoch_steps {args.epoch_steps}: Tonic "
                         f"logs only at epoch ends, so its log would stop short of the budget")
    failed = 0
    for environment in args.environments:
        builder(environment)
        for agent in args.agents:
            for seed in seeds:
                failed += not run_one(source, environment, agent, seed, args.steps, data, work, args.epoch_steps)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
