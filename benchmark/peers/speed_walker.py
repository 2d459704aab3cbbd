"""Env steps/s of the original Tonic (v0.3, torch) and tonic_trl, agent by agent, on walker-walk.

    python -m benchmark.peers.speed_walker TONIC_SOURCE [--agents A2C TRPO ...] [--rounds 2] [--work DIR]

For each agent, runs alternate between the libraries (Tonic, ours, Tonic, ours, ...),
one process at a time, one torch thread each (`OMP_NUM_THREADS=1` and
`torch.set_num_threads(1)`), seed 0, no test episodes. Each run is the library's
own `train` script with its default agent, except the off-policy warm-up (below),
and logs a row every WINDOW_EPOCH steps; the speed is
(steps_b - steps_a) / (seconds_b - seconds_a) between the log rows that bound the
window, so start-up and the first update phases are left out.

- On-policy (A2C, TRPO, PPO): Tonic's defaults; the window is steps 4096-12288,
  two full cycles of a 4096-step segment collection plus its update.
- Off-policy (DDPG, TD3, D4PG, SAC): the first update at step 1,000 and the end of
  uniform actions at 2,000 (Tonic: 10,000 and 20,000), to spare CPU; everything
  that costs time per step is Tonic's default (50 batches of 100 every 50 steps,
  the networks, 5-step returns for D4PG). The window is steps 3000-5000.
- MPO: the first update at 1,000; window 2000-3000 (it samples its policy from
  step 0, so there is no uniform phase to skip).

With `--slices SECONDS` the two libraries' runs of a round share the time instead of
following each other: both start, each stops itself (SIGSTOP) at its window's first row, and
then they take turns, SECONDS of running each, until both have ended; each run goes two epochs
past its window so that neither window ends alone. Only one run computes at any moment, as in
the sequential rounds, but both windows now span the same minutes of the host, so a slow spell
of a shared host slows both instead of landing on one side of the ratio. The speeds are per CPU
second (a stopped process uses none); the wall clock counts the other run's turns.

With `--other CHECKOUT` each round also runs tonic_trl from that checkout (its folder on
PYTHONPATH) after ours, and reports ours/other per round: a paired A/B of two versions of
tonic_trl next to Tonic; `--layer-off` runs ours once more with the fast layer off
(`TONIC_TRL_FAST=0`) and reports on/off per round, what the layer buys on each agent;
`--skip-tonic` leaves Tonic out of the rounds.

Both libraries also log the process's CPU time per epoch (`train/cpu_seconds`, through
a `--before_training` snippet that only observes the logger), so each run gives env steps
per wall-clock second and per CPU second over the window. Prints one line per run and,
per agent, each round's ratios ours/Tonic (a round is a Tonic run followed by ours) and
their medians.
"""

import argparse
import csv
import os
import shutil
import signal
import statistics
import subprocess
import sys
import time

ADAPTER = os.path.join(os.path.dirname(os.path.abspath(__file__)), "tonic_v03.py")
ON_POLICY = ("A2C", "TRPO", "PPO")
AGENTS = ON_POLICY + ("DDPG", "TD3", "D4PG", "SAC", "MPO")
ENVIRONMENT = "walker-walk"
# Both log the process's CPU time (time.process_time) in each epoch row, as train/cpu_seconds,
# by observing the logger: nothing in either loop changes. On a shared host the CPU time a
# process used is a steadier measure of its work than the wall clock.
def cpu_clock(library, stop_after=None):
    """The --before_training snippet that logs the CPU time at each epoch row; with
    `stop_after` (--slices), the process also stops itself (SIGSTOP) after that many rows."""
    stop, state = "", ""
    if stop_after is not None:
        state = ", _os=__import__('os'), _rows=[]"
        stop = (f", _rows.append(0), len(_rows) == {stop_after} and "
                "_os.kill(_os.getpid(), __import__('signal').SIGSTOP)")
    if library == "tonic":
        return ("_logger = tonic.logger.get_current_logger(); "
                f"_logger.dump = lambda *a, _dump=_logger.dump, _store=_logger.store, _time=__import__('time'){state}: "
                f"(_store('train/cpu_seconds', _time.process_time()), _dump(*a){stop})[1]")
    return (f"trainer.register_hook('epoch_end', lambda trainer, _time=__import__('time'){state}: "
            f"({{'train/cpu_seconds': _time.process_time()}}{stop},)[0])")


def schedule(agent):
    """(steps, epoch_steps, window start, window end)."""
    if agent in ON_POLICY:
        return 12288, 4096, 4096, 12288
    if agent == "MPO":
        return 3000, 1000, 2000, 3000
    return 5000, 1000, 3000, 5000


def agent_arguments(agent, package):
    """The constructor arguments: only the off-policy warm-up differs from the defaults."""
    if agent in ON_POLICY:
        return ""
    return_steps = ", return_steps=5" if agent in ("D4PG", "MPO") else ""
    replay = f"replay={package}.replays.Buffer(steps_before_batches=1000{return_steps})"
    if agent == "MPO":
        return replay
    noise = "NoActionNoise" if agent == "SAC" else "NormalActionNoise"
    return f"{replay}, exploration={package}.explorations.{noise}(start_steps=2000)"


def commands(library, agent, source, sliced=False):
    steps, epoch_steps, start, _ = schedule(agent)
    clock = cpu_clock(library, start // epoch_steps if sliced else None)
    if sliced:
        steps += 2 * epoch_steps
    trainer = f"Trainer(steps={steps}, epoch_steps={epoch_steps}, save_steps=10**9, test_episodes=0, show_progress=False)"
    if library == "tonic":
        return [sys.executable, ADAPTER, source, "--threads", "1", "--",
                "--header", "import tonic.torch", "--agent", f"tonic.torch.agents.{agent}({agent_arguments(agent, 'tonic')})",
                "--environment", f"tonic.environments.ControlSuite({ENVIRONMENT!r})",
                "--trainer", f"tonic.{trainer}", "--before_training", clock,
                "--seed", "0", "--name", f"Tonic-{agent}"]
    return [sys.executable, "-m", "tonic_trl.train",
            "--header", "import torch; torch.set_num_threads(1)",
            "--agent", f"tonic_trl.agents.{agent}({agent_arguments(agent, 'tonic_trl')})",
            "--environment", f"tonic_trl.envs.ControlSuite({ENVIRONMENT!r})",
            "--trainer", f"tonic_trl.{trainer}", "--before_training", clock,
            "--seed", "0", "--name", agent]


def window_speed(log_path, start, end):
    """(env steps per wall-clock second, env steps per CPU second) between the rows at start and end."""
    with open(log_path, newline="") as file:
        rows = {round(float(row["train/steps"])): row for row in csv.DictReader(file)}
    if start not in rows or end not in rows:
        raise RuntimeError(f"{log_path}: no rows at steps {start} and {end} (rows at {sorted(rows)})")
    return tuple((end - start) / (float(rows[end][key]) - float(rows[start][key]))
                 for key in ("train/seconds", "train/cpu_seconds"))


def launch(library, agent, source, work, checkout=None, sliced=False, layer_off=False):
    """Starts one run of `library` ("tonic" or "ours"; with `checkout`, tonic_trl from that
    folder; with `layer_off`, ours without the fast layer): (process, its log's path)."""
    folder = os.path.join(work, "other" if checkout else "off" if layer_off else library)
    name = f"Tonic-{agent}" if library == "tonic" else agent
    shutil.rmtree(os.path.join(folder, ENVIRONMENT, name), ignore_errors=True)
    os.makedirs(folder, exist_ok=True)
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", **({"TONIC_TRL_FAST": "0"} if layer_off else {}))
    if checkout is not None:
        env["PYTHONPATH"] = os.pathsep.join([os.path.abspath(checkout), *filter(None, [env.get("PYTHONPATH")])])
    with open(os.path.join(folder, f"{agent}.out"), "w") as output:
        process = subprocess.Popen(commands(library, agent, source, sliced), cwd=folder, env=env,
                                   stdout=output, stderr=subprocess.STDOUT)
    return process, os.path.join(folder, ENVIRONMENT, name, "0", "log.csv")


def run(library, agent, source, work, checkout=None, layer_off=False):
    """One run, alone: its window's (steps per wall-clock second, steps per CPU second)."""
    process, log_path = launch(library, agent, source, work, checkout, layer_off=layer_off)
    if process.wait():
        raise RuntimeError(f"{library} {agent} failed (exit {process.returncode}), see {log_path}")
    _, _, start, end = schedule(agent)
    return window_speed(log_path, start, end)


def wait_stopped(process, what):
    """Waits until `process` stops; False once it has ended (a failure raises)."""
    _, status = os.waitpid(process.pid, os.WUNTRACED)
    if os.WIFSTOPPED(status):
        return True
    process.returncode = os.waitstatus_to_exitcode(status)
    if process.returncode:
        raise RuntimeError(f"{what} failed (exit {process.returncode})")
    return False


def run_sliced(agent, source, work, slice_seconds, tonic_first):
    """One round of --slices: Tonic's and ours' windows' steps per CPU second."""
    runs = {library: launch(library, agent, source, work, sliced=True) for library in ("tonic", "ours")}
    try:
        for library, (process, _) in runs.items():
            if not wait_stopped(process, f"{library} {agent}"):
                raise RuntimeError(f"{library} {agent} ended before its window")
        turns = ["tonic", "ours"] if tonic_first else ["ours", "tonic"]
        while turns:
            for library in list(turns):
                process = runs[library][0]
                os.kill(process.pid, signal.SIGCONT)
                time.sleep(slice_seconds)
                os.kill(process.pid, signal.SIGSTOP)
                if not wait_stopped(process, f"{library} {agent}"):
                    turns.remove(library)
    finally:
        for process, _ in runs.values():
            if process.returncode is None:
                process.kill()  # (SIGKILL ends a stopped process too)
                process.wait()
    _, _, start, end = schedule(agent)
    return tuple(window_speed(runs[library][1], start, end)[1] for library in ("tonic", "ours"))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", help="folder holding Tonic's tonic/ package")
    parser.add_argument("--agents", nargs="+", default=list(AGENTS), choices=AGENTS)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--work", default=os.path.join("benchmark", "runs", "speed_walker"))
    parser.add_argument("--other", help="another tonic_trl checkout, run after ours in each round")
    parser.add_argument("--layer-off", action="store_true", help="also ours with the fast layer off, after ours")
    parser.add_argument("--skip-tonic", action="store_true", help="run only ours (and --other, --layer-off)")
    parser.add_argument("--slices", type=float, metavar="SECONDS",
                        help="run each round's two libraries in turns of SECONDS (CPU-time speeds only)")
    args = parser.parse_args(argv)
    if args.slices is not None and (args.other or args.layer_off or args.skip_tonic or args.slices <= 0):
        parser.error("--slices takes a positive number of seconds, and none of --other, --layer-off, --skip-tonic")
    source, work = os.path.abspath(args.source), os.path.abspath(args.work)
    print(f"# {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}, {ENVIRONMENT}, one thread, "
          f"{args.rounds} rounds (Tonic, ours{', other' if args.other else ''}{', layer off' if args.layer_off else ''}), env steps/s over each agent's window", flush=True)
    summary, paired, layer = [], [], []
    for agent in args.agents:
        wall, cpu, other_wall, other_cpu, off_wall, off_cpu = [], [], [], [], [], []
        for round_index in range(args.rounds):
            if args.slices:
                tonic, ours = run_sliced(agent, source, work, args.slices, tonic_first=round_index % 2 == 0)
                cpu.append(ours / tonic)
                print(f"{agent:5s} round {round_index}: steps per CPU second, in turns of {args.slices:g} s: "
                      f"ours {ours:6.1f} | Tonic {tonic:6.1f}, ours/Tonic {cpu[-1]:4.2f}", flush=True)
                continue
            tonic = None if args.skip_tonic else run("tonic", agent, source, work)
            ours = run("ours", agent, source, work)
            line = f"{agent:5s} round {round_index}: steps/s wall, per CPU second: ours {ours[0]:6.1f}, {ours[1]:6.1f}"
            if tonic is not None:
                wall.append(ours[0] / tonic[0])
                cpu.append(ours[1] / tonic[1])
                line += f" | Tonic {tonic[0]:6.1f}, {tonic[1]:6.1f}, ours/Tonic {wall[-1]:4.2f}, {cpu[-1]:4.2f}"
            if args.other:
                other = run("ours", agent, source, work, checkout=args.other)
                other_wall.append(ours[0] / other[0])
                other_cpu.append(ours[1] / other[1])
                line += f" | other {other[0]:6.1f}, {other[1]:6.1f}, ours/other {other_wall[-1]:5.3f}, {other_cpu[-1]:5.3f}"
            if args.layer_off:
                off = run("ours", agent, source, work, layer_off=True)
                off_wall.append(ours[0] / off[0])
                off_cpu.append(ours[1] / off[1])
                line += f" | layer off {off[0]:6.1f}, {off[1]:6.1f}, on/off {off_wall[-1]:5.3f}, {off_cpu[-1]:5.3f}"
            print(line, flush=True)
        if cpu:
            summary.append((agent, wall, cpu))
        if other_wall:
            paired.append((agent, other_wall, other_cpu))
        if off_wall:
            layer.append((agent, off_wall, off_cpu))
    for title, rows in (("ours/Tonic", summary), (f"ours/other ({args.other})", paired), ("layer on/off", layer)):
        if not rows:
            continue
        if args.slices:  # (CPU time only)
            print(f"\n| agent | CPU-time ratios per round ({title}, in turns of {args.slices:g} s) | median |")
            print("|---|---|---|")
            for agent, _, cpu in rows:
                print(f"| {agent} | {', '.join(f'{ratio:.3f}' for ratio in cpu)} | {statistics.median(cpu):.3f} |")
            continue
        print(f"\n| agent | wall-clock ratios per round ({title}) | median | CPU-time ratios | median |")
        print("|---|---|---|---|---|")
        for agent, wall, cpu in rows:
            print(f"| {agent} | {', '.join(f'{ratio:.3f}' for ratio in wall)} | {statistics.median(wall):.3f} | "
                  f"{', '.join(f'{ratio:.3f}' for ratio in cpu)} | {statistics.median(cpu):.3f} |")


if __name__ == "__main__":
    main()
