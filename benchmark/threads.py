"""Many runs on one machine: K copies of the README's main job started at once, for each system.

    python benchmark/threads.py --steps 2000 --copies 1 2 4 --rounds 3 --out benchmark/results/threads.md

The job is the README's: TD3 on Pendulum-v1 with 1,000 uniform-random warm-up steps before
the first update, here for `--steps` env steps (one epoch, its 5 test episodes and one
checkpoint at the end, as in the README's trainer). Systems, each at its own thread defaults:
- default: `python -m tonic_trl.train`, no thread flag (tonic_trl/threads.py's rule: 1 thread);
- threads-N: the same with `--threads N`, for every N from 1 to the usable cores;
- sb3: Stable-Baselines3's TD3 at its defaults (batch 256, [400, 300] networks, an update
  per env step, torch's own thread count), `learning_starts=1000`; no test episodes;
- tonic: the original Tonic v0.3's TD3 through benchmark/peers/tonic_v03.py, the same
  replay and exploration settings as tonic_trl's run, torch's own thread count.
Each system first runs once, untimed, for a few steps, so that no batch pays for a cold
disk cache or Python's first bytecode compilation. In each of `--rounds` rounds, for each K in
`--copies`, the systems take turns, the default first; the K copies (seeds 0..K-1) start together
in fresh processes, after a rest of `--settle` seconds, and the next batch starts when all have
ended. To bound the time on a busy machine, another system's batch is stopped at `--cap` times
the default's batch wall time at that K (or at `--timeout`): its throughput is then reported as
an upper bound, "< x", and the default's ratio to it as a lower bound, "> r". Each process's environment
is the script's without OMP_NUM_THREADS, MKL_NUM_THREADS, OMP_WAIT_POLICY and GOMP_SPINCOUNT,
so every system runs at its own defaults. Measured per batch: total env steps per second
(K x steps over the wall time from the start to the last exit, start-up included), each
run's wall time, and CPU seconds (user + system, from wait4) per env step.
"""

import argparse
import os
import platform
import shlex
import shutil
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
WARMUP = 1000
CLEARED = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OMP_WAIT_POLICY", "GOMP_SPINCOUNT")
TD3 = (f"TD3(replay={{replays}}.Buffer(steps_before_batches={WARMUP}), "
       f"exploration={{explorations}}.NormalActionNoise(start_steps={WARMUP}))")


def trainer(prefix, steps):
    return f"{prefix}.Trainer(steps={steps}, epoch_steps={steps}, save_steps={steps})"


def command(system, steps, seed, folder, tonic_source):
    """The command line of one run of `system`, started in `folder`."""
    if system == "default" or system.startswith("threads-"):
        flags = [] if system == "default" else ["--threads", system.split("-")[1]]
        return [sys.executable, "-m", "tonic_trl.train",
                "--agent", "tonic_trl.agents." + TD3.format(replays="tonic_trl.replays",
                                                            explorations="tonic_trl.explorations"),
                "--environment", "tonic_trl.envs.Gym('Pendulum-v1')", "--trainer", trainer("tonic_trl", steps),
                "--seed", str(seed), *flags]
    if system == "sb3":
        return [sys.executable, os.path.abspath(__file__), "--sb3-run", str(steps), str(seed)]
    if system == "tonic":
        return [sys.executable, os.path.join(ROOT, "benchmark", "peers", "tonic_v03.py"), tonic_source,
                "--root", folder, "--", "--header", "import tonic.torch",
                "--agent", "tonic.torch.agents." + TD3.format(replays="tonic.replays", explorations="tonic.explorations"),
                "--environment", "tonic.environments.Gym('Pendulum-v1')", "--trainer", trainer("tonic", steps),
                "--seed", str(seed)]
    raise ValueError(f"unknown system {system!r}")


def sb3_run(steps, seed):
    """SB3's TD3 at its defaults, with the job's warm-up."""
    import gymnasium
    from stable_baselines3 import TD3 as SB3TD3
    SB3TD3("MlpPolicy", gymnasium.make("Pendulum-v1"), learning_starts=WARMUP, seed=seed, verbose=0).learn(steps)


def batch(system, copies, steps, folder, tonic_source, timeout):
    """Starts `copies` runs at once; returns their (wall seconds, CPU seconds, exit code) and the
    batch's wall time (None for a run still going at `timeout`, which is then killed)."""
    environment = {key: value for key, value in os.environ.items() if key not in CLEARED}
    environment["PYTHONPATH"] = os.pathsep.join([ROOT, environment.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    shutil.rmtree(folder, ignore_errors=True)
    runs = {}
    start = time.monotonic()
    for seed in range(copies):
        run_folder = os.path.join(folder, str(seed))
        os.makedirs(run_folder)
        with open(os.path.join(run_folder, "output.txt"), "w") as output:
            process = subprocess.Popen(command(system, steps, seed, run_folder, tonic_source), cwd=run_folder,
                                       env=environment, stdin=subprocess.DEVNULL, stdout=output,
                                       stderr=subprocess.STDOUT)
        runs[process.pid] = process
    results = {}
    while len(results) < copies:
        pid, status, usage = os.wait4(-1, os.WNOHANG)
        if pid == 0:
            if time.monotonic() - start > timeout:
                for process in runs.values():
                    if process.pid not in results:
                        process.kill()
                        process.wait()
                        results[process.pid] = (None, None, "killed")
                break
            time.sleep(0.05)
            continue
        if pid in runs:
            runs[pid].returncode = os.waitstatus_to_exitcode(status)  # reaped here, not by Popen
            results[pid] = (time.monotonic() - start, usage.ru_utime + usage.ru_stime, runs[pid].returncode)
    wall = time.monotonic() - start
    ordered = [results[pid] for pid in runs]
    return ordered, (None if any(result[0] is None for result in ordered) else wall)


def machine():
    model = next((line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name")),
                 platform.processor())
    return f"{os.cpu_count()} CPU cores ({model}), Python {platform.python_version()}"


def versions():
    import importlib.metadata
    return ", ".join(f"{name} {importlib.metadata.version(name)}"
                     for name in ("torch", "torchrl", "stable-baselines3", "gymnasium"))


def commit():
    def git(*arguments):
        return subprocess.run(["git", "-C", ROOT, *arguments], capture_output=True, text=True).stdout.strip()
    return git("rev-parse", "--short", "HEAD") + ("+changes" if git("status", "--porcelain", "--untracked-files=no") else "")


def usable_cores_and_default():
    """This machine's usable cores and the default rule's thread count for the job."""
    sys.path.insert(0, ROOT)
    from tonic_trl.threads import default_threads, usable_cores  # (its OMP_WAIT_POLICY is CLEARED for the runs)
    return usable_cores(), default_threads(usable_cores(), 1, "cpu")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--copies", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--systems", nargs="+", help="default: default, threads-1..threads-<cores>, sb3, tonic")
    parser.add_argument("--tonic", default="/work/scratch/tonic_v03", help="folder holding Tonic v0.3's tonic/")
    parser.add_argument("--root", default="/tmp/threads_benchmark", help="where the runs' folders go")
    parser.add_argument("--timeout", type=float, default=600, help="seconds a batch may take before it is stopped")
    parser.add_argument("--cap", type=float, default=1.6,
                        help="stop another system's batch at this many times the default's wall time at that K")
    parser.add_argument("--out", help="write the results' Markdown section here")
    parser.add_argument("--rounds", type=int, default=1,
                        help="repeat every K's batches this many times, interleaved; ratios per round and their median")
    parser.add_argument("--settle", type=float, default=15, help="seconds of rest before each batch")
    parser.add_argument("--no-warmup", action="store_true", help="skip each system's untimed first run")
    parser.add_argument("--sb3-run", nargs=2, type=int, metavar=("STEPS", "SEED"), help=argparse.SUPPRESS)
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(argv)
    if args.sb3_run:
        return sb3_run(*args.sb3_run)
    cores, default = usable_cores_and_default()
    systems = args.systems or ["default", *(f"threads-{n}" for n in range(1, cores + 1)), "sb3", "tonic"]
    rows, began = [], time.monotonic()
    loads = [os.getloadavg()]
    if not args.no_warmup:
        for system in systems:
            batch(system, 1, WARMUP // 10, os.path.join(args.root, f"warmup-{system}"), args.tonic, args.timeout)
    for round_ in range(args.rounds):
        for copies in args.copies:
            timeout = args.timeout
            for system in systems:
                time.sleep(args.settle)  # the previous batch's exit (freed memory, page cache) out of this one
                load = os.getloadavg()[0]
                folder = os.path.join(args.root, f"{system}-{copies}")
                results, wall = batch(system, copies, args.steps, folder, args.tonic, timeout)
                failed = [code for _, _, code in results if code not in (0, "killed")]
                cpu = sum(result[1] for result in results if result[1] is not None)
                done = wall is not None and not failed
                row = {"system": system, "copies": copies, "round": round_, "wall": wall, "load": load,
                       "failed": failed, "runs": [result[0] for result in results],
                       "steps_per_second": copies * args.steps / wall if done else None,
                       "bound": copies * args.steps / timeout if wall is None and not failed else None,
                       "cpu_per_step": cpu / (copies * args.steps) if done else None}
                if system == "default" and done:
                    timeout = min(args.timeout, args.cap * wall)
                if system == "default":  # the rule's choice, per run
                    row["threads"] = [run_threads(os.path.join(folder, str(seed))) for seed in range(copies)]
                rows.append(row)
                print(line(row), flush=True)
    loads.append(os.getloadavg())
    text = report(rows, args, argv, cores, default, loads, time.monotonic() - began)
    print(text)
    if args.out:
        with open(args.out, "w") as file:
            file.write(text)
    return 0


def run_threads(folder):
    """The torch thread count a tonic_trl run in `folder` recorded, or "?"."""
    import glob
    import yaml
    for path in glob.glob(os.path.join(folder, "*", "*", "*", "config.yaml")):
        return yaml.safe_load(open(path))["resolved"].get("threads", "?")
    return "?"


def line(row):
    runs = ", ".join("stopped" if wall is None else f"{wall:.0f}" for wall in row["runs"])
    if row.get("threads"):
        runs += f" ({'/'.join(map(str, row['threads']))} thread(s))"
    if row["failed"]:
        return f"| {row['copies']} | {row['system']} | failed (exit {row['failed']}) | {runs} | | {row['load']:.1f} |"
    if row["steps_per_second"] is None:
        return f"| {row['copies']} | {row['system']} | < {row['bound']:.1f} | {runs} | | {row['load']:.1f} |"
    return (f"| {row['copies']} | {row['system']} | {row['steps_per_second']:.1f} | {runs} | "
            f"{1000 * row['cpu_per_step']:.2f} | {row['load']:.1f} |")


def report(rows, args, argv, cores, default, loads, seconds):
    found = {(row["system"], row["copies"], row["round"]): row for row in rows}
    rounds = range(args.rounds)

    def speed(system, copies, round_):
        """(steps/s, True) measured, (bound, False) for a stopped batch, or (None, True)."""
        row = found.get((system, copies, round_))
        if row is None or row["failed"]:
            return None, True
        return (row["steps_per_second"], True) if row["steps_per_second"] is not None else (row["bound"], False)

    def ratio(a, b):
        (a, _), (b, measured) = a, b
        return None if a is None or b is None else (a / b, measured)

    def ratios(values):
        """The median of a K's per-round ratios, then each round's ("> r": a stopped peer)."""
        shown = [value for value in values if value is not None]
        if not shown:
            return "-"
        def text(value):
            return f"{'' if value[1] else '> '}{value[0]:.2f}x"
        middle = sorted(shown)[len(shown) // 2]
        return text(middle) + ("" if len(shown) == 1 else f" ({', '.join(map(text, shown))})")

    def cpu(copies, round_):
        row, first = found.get(("default", copies, round_)), found.get(("default", args.copies[0], round_))
        if row is None or first is None or row["cpu_per_step"] is None or first["cpu_per_step"] is None:
            return None
        return row["cpu_per_step"] / first["cpu_per_step"], True

    lines = [f"## {time.strftime('%Y-%m-%d')}, commit {commit()}: {args.steps}-step TD3 Pendulum-v1, "
             f"K = {', '.join(map(str, args.copies))} copies at once, {args.rounds} round(s)", "",
             f"    python benchmark/threads.py {shlex.join(argv)}", "",
             f"Machine: {machine()}, {cores} usable; {versions()}. Load average (1, 5, 15 min) "
             f"{'/'.join(f'{value:.1f}' for value in loads[0])} at the start and "
             f"{'/'.join(f'{value:.1f}' for value in loads[-1])} at the end, {seconds / 60:.0f} min in all; "
             "each row's load is the 1-minute average as its batch started. The default rule gives "
             f"{default} thread(s); each run's count is in its config.yaml.", "",
             "| K | system | total env steps/s | each run's wall (s) | CPU ms per env step | load |",
             "|---|---|---|---|---|---|", *map(line, rows), ""]
    fixed = sorted({system for system, _, _ in found if system.startswith("threads-")})
    lines.append("Ratios of total throughput: the median over rounds, then each round's.")
    lines.append("")
    lines.append("| K | default / best fixed | default / sb3 | default / tonic | default CPU per step / K=1's |")
    lines.append("|---|---|---|---|---|")
    for copies in args.copies:
        def best(round_):
            return max((speed(system, copies, round_) for system in fixed
                        if speed(system, copies, round_)[0] is not None), default=(None, True))
        mine = {round_: speed("default", copies, round_) for round_ in rounds}
        lines.append(f"| {copies} | {ratios([ratio(mine[r], best(r)) for r in rounds])} | "
                     f"{ratios([ratio(mine[r], speed('sb3', copies, r)) for r in rounds])} | "
                     f"{ratios([ratio(mine[r], speed('tonic', copies, r)) for r in rounds])} | "
                     f"{ratios([cpu(copies, r) for r in rounds])} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
