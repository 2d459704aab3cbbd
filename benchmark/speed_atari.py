"""PPO on Atari, end to end: tonic_trl's `agents.atari.PPO()` against CleanRL's ppo_atari.py.

    python -m benchmark.speed atari --cleanrl CLEANRL_SOURCE [--game Breakout] [--steps 6144] [--rounds 3]
                                    [--systems tonic_trl,tonic_trl-shared,cleanrl]

Both train on the game from scratch with 8 envs stepped in turn in one process (tonic_trl:
`--sequential 8` over `envs.Atari(GAME)`; CleanRL: its `SyncVectorEnv` over
`GAMENoFrameskip-v4` with its wrappers, the same DQN protocol), segments of 128 steps per env,
4 epochs of 4 minibatches, one torch thread, on the CPU. Systems:
- `tonic_trl`: `agents.atari.PPO()`, separate encoders (its default; Tonic's PPO steps the
  actor's and the critic's losses with one optimizer each);
- `tonic_trl-shared`: `agents.atari.PPO(shared_encoder=True)`, one encoder as CleanRL's;
- `cleanrl`: ppo_atari.py unmodified, through `benchmark/peers/cleanrl_atari.py`
  (CLEANRL_SOURCE holds its `cleanrl/` and `cleanrl_utils/`, see that module).
Each run is a fresh process; the speed is env steps per CPU second of that process between the
ends of its 2nd and last segments (start-up and the first update out), from the rows each
writes at every segment's end (tonic_trl's log.csv with a CPU-time column, CleanRL's
`charts/SPS` rows). The systems alternate round after round; the table gives each round's
ratio to CleanRL and their median.
"""

import argparse
import csv
import os
import shutil
import statistics
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SEGMENT = 8 * 128  # env steps per PPO iteration, both libraries
SYSTEMS = ("tonic_trl", "tonic_trl-shared", "cleanrl")


def ours_command(game, steps, shared):
    from benchmark.peers.speed_walker import cpu_clock
    agent = "tonic_trl.agents.atari.PPO(shared_encoder=True)" if shared else "tonic_trl.agents.atari.PPO()"
    return [sys.executable, "-m", "tonic_trl.train", "--agent", agent, "--sequential", "8",
            "--environment", f"tonic_trl.envs.Atari({game!r})",
            "--trainer", f"tonic_trl.Trainer(steps={steps}, epoch_steps={SEGMENT}, save_steps=10**9, "
                         "test_episodes=0, show_progress=False)",
            "--before_training", cpu_clock("ours"), "--seed", "0", "--name", "speed", "--environment_name", "atari"]


def cleanrl_command(source, game, steps, log):
    return [sys.executable, "-m", "benchmark.peers.cleanrl_atari", source, "--log", log, "--",
            "--env-id", f"{game}NoFrameskip-v4", "--total-timesteps", str(steps), "--seed", "1", "--no-cuda"]


def window(points, start, end):
    """Env steps per CPU second between the rows at steps `start` and `end` ({steps: cpu seconds})."""
    if start not in points or end not in points:
        raise RuntimeError(f"no rows at steps {start} and {end} (rows at {sorted(points)})")
    return (end - start) / (points[end] - points[start])


def measure(system, args, work):
    """One run in a fresh process: its env steps per CPU second over the window."""
    folder = tempfile.mkdtemp(dir=work)
    environment = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1",
                       PYTHONPATH=os.pathsep.join(filter(None, [ROOT, os.environ.get("PYTHONPATH")])))
    if system == "cleanrl":
        log = os.path.join(folder, "cleanrl")
        command = cleanrl_command(os.path.abspath(args.cleanrl), args.game, args.steps, log)
    else:
        command = ours_command(args.game, args.steps, shared=system == "tonic_trl-shared")
    output = subprocess.run(command, cwd=folder, env=environment, capture_output=True, text=True)
    if output.returncode:
        raise RuntimeError(f"{system} failed:\n{output.stdout[-2000:]}\n{output.stderr[-3000:]}")
    if system == "cleanrl":
        with open(os.path.join(log, "scalars.csv"), newline="") as file:
            points = {int(row["step"]): float(row["cpu_seconds"]) for row in csv.DictReader(file)
                      if row["tag"] == "charts/SPS"}
    else:
        with open(os.path.join(folder, "atari", "speed", "0", "log.csv"), newline="") as file:
            points = {round(float(row["train/steps"])): float(row["train/cpu_seconds"]) for row in csv.DictReader(file)}
    shutil.rmtree(folder, ignore_errors=True)
    last = args.steps // SEGMENT * SEGMENT
    return window(points, 2 * SEGMENT, last)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cleanrl", required=True, help="folder holding CleanRL's cleanrl/ and cleanrl_utils/")
    parser.add_argument("--game", default="Breakout")
    parser.add_argument("--steps", type=int, default=6 * SEGMENT)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--systems", default=",".join(SYSTEMS))
    parser.add_argument("--work", default=None, help="a folder for the runs (default: a temporary one)")
    args = parser.parse_args()
    systems = args.systems.split(",")
    unknown = sorted(set(systems) - set(SYSTEMS))
    if unknown or "cleanrl" not in systems:
        parser.error(f"--systems takes cleanrl and any of {', '.join(SYSTEMS)}; unknown: {', '.join(unknown) or '-'}")
    if args.steps < 3 * SEGMENT:
        parser.error(f"--steps must cover at least 3 segments ({3 * SEGMENT})")
    work = args.work or tempfile.mkdtemp(prefix="speed_atari_")
    os.makedirs(work, exist_ok=True)
    rates = {system: [] for system in systems}
    for round_index in range(args.rounds):
        for system in systems:
            rates[system].append(measure(system, args, work))
            print(f"round {round_index} {system}: {rates[system][-1]:.1f} env steps per CPU second", flush=True)
    print(f"\n{args.rounds} rounds on {args.game}, {args.steps} steps each, window {2 * SEGMENT}-"
          f"{args.steps // SEGMENT * SEGMENT}, one thread\n")
    print("| system | env steps per CPU second, per round | median | ratio to CleanRL, per round | median |")
    print("|---|---|---|---|---|")
    for system in systems:
        ratios = [rate / base for rate, base in zip(rates[system], rates["cleanrl"])]
        print(f"| {system} | {', '.join(f'{rate:.1f}' for rate in rates[system])} | {statistics.median(rates[system]):.1f} | "
              f"{', '.join(f'{ratio:.2f}' for ratio in ratios)} | {statistics.median(ratios):.2f} |")


if __name__ == "__main__":
    main()
