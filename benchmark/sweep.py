"""Runs every (agent, environment, seed) of a benchmark through `python -m tonic_trl.train`.

    python -m benchmark.sweep --agents NormalRandom OrnsteinUhlenbeck \\
        --environments Pendulum-v1 cartpole-swingup --seeds 0-2 \\
        --trainer "tonic_trl.Trainer(steps=100000, show_progress=False)" --root runs

Agents are snippets or names in `tonic_trl.agents` (`PPO` means
`tonic_trl.agents.PPO()`); environments are snippets or names: `Pendulum-v1`
(gymnasium), `walker-walk` (ControlSuite), `AntBulletEnv-v0` (Bullet). Write
`LABEL=SNIPPET` to choose the run folder's name. Seeds are `0-9`, `0,2,5` or both.

Each run is its own `python -m tonic_trl.train` process started in `--root`, so
its folder `<root>/<env>/<agent>/<seed>/` holds config.yaml, log.csv, checkpoints
and the process's output in sweep.log. Complete runs are skipped, interrupted
runs resume from their last checkpoint (`--path`), and a run that can't resume
(a log.csv but no checkpoint, or checkpoints but no log.csv) is moved aside to
`<root>/.sweep/discarded/<time>/` and started again. Runs go to a local pool of
`--workers` processes, or with `--backend ray --address HOST:PORT` one Ray task
per run to an existing cluster whose nodes share `--root` at the same path.

Exit codes: 0 every run is complete, 1 some runs failed (listed), 2 bad input,
130 interrupted (rerun the same command to go on).

The parts, by concern, are in `benchmark/sweeping/`: the input (`inputs`), one run (`runs`), the
local pool and Ray (`backends`), the final table (`report`); this module is the command line.
"""

import argparse
import datetime
import os
import shlex
import signal
import sys

if __package__ in (None, ""):  # run as `python benchmark/sweep.py`: the repository's root is not on the path
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from benchmark.sweeping.backends import Progress, connect_ray, import_ray, run_local, run_ray
from benchmark.sweeping.inputs import BadInput, parse_seeds, resolve
from benchmark.sweeping.report import table
from benchmark.sweeping.runs import DISCARDED, cpu_count, discarded_path, state_of, train_arguments

OK, FAILED, BAD_INPUT, INTERRUPTED = 0, 1, 2, 130
SCORE = "test/episode_score/mean"


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise BadInput(f"{message} (see --help)")


def parser():
    parser = _Parser(prog="python -m benchmark.sweep", description=__doc__.split("\n\n")[0],
                     formatter_class=argparse.RawDescriptionHelpFormatter,
                     epilog="\n\n".join(__doc__.split("\n\n")[1:]))
    add = parser.add_argument
    add("--agents", "--agent", nargs="+", required=True, metavar="AGENT",
        help="names in tonic_trl.agents (PPO) or snippets; LABEL=SNIPPET names the run folder")
    add("--environments", "--environment", "--envs", "--env", nargs="+", required=True, metavar="ENV",
        help="Pendulum-v1, walker-walk, AntBulletEnv-v0 or snippets; LABEL=SNIPPET names the folder")
    add("--seeds", nargs="+", default=["0"], help="e.g. 0-9, 0,2,5 (default: 0)")
    add("--trainer", default="tonic_trl.Trainer()", help="trainer snippet (default: tonic_trl.Trainer())")
    add("--header", help="Python code run before the snippets are evaluated, as in train")
    add("--parallel", type=int, default=1, help="passed to train")
    add("--sequential", type=int, default=1, help="passed to train")
    add("--root", default=".", help="folder of the run folders (default: the current folder)")
    add("--backend", choices=("local", "ray"), default="local")
    add("--workers", type=int, help="local runs at a time (default: the usable cores // --parallel)")
    add("--threads", type=int, help="torch threads per run, passed to train (default: train's own rule, "
        "tonic_trl/threads.py, locally; --cpus-per-run on Ray)")
    add("--address", help="Ray cluster: HOST:PORT, ray://HOST:PORT or auto (default: auto)")
    add("--cpus-per-run", type=int, help="Ray CPUs reserved per run (default: --parallel)")
    add("--wandb", nargs="?", const="online", choices=("online", "offline"),
        help="log every run to Weights & Biases (grouped by env/agent: a group holds the seeds)")
    add("--wandb_project", help="W&B project of the runs")
    add("--wandb_entity", help="W&B entity (user or team) of the runs")
    add("--score", default=SCORE, help=f"log.csv column of the final table (default: {SCORE})")
    add("--dry-run", action="store_true", help="print the commands, one per line, and run nothing")
    return parser


def plan(args):
    if args.backend != "ray" and (args.address or args.cpus_per_run):
        raise BadInput("--address and --cpus-per-run are for --backend ray")
    if (args.wandb_project or args.wandb_entity) and not args.wandb:
        raise BadInput("--wandb_project and --wandb_entity are for W&B runs: add --wandb (or --wandb offline)")
    if args.backend == "ray" and args.workers:
        raise BadInput("--workers is for the local backend: on Ray, --cpus-per-run sets how many runs fit a node")
    for flag in ("parallel", "sequential", "workers", "threads", "cpus_per_run"):
        value = getattr(args, flag)
        if value is not None and value < 1:
            raise BadInput(f"--{flag.replace('_', '-')} must be at least 1, not {value}")
    seeds = parse_seeds(args.seeds)
    root = os.path.abspath(args.root)
    if os.path.exists(root) and not os.path.isdir(root):
        raise BadInput(f"--root {args.root} is not a folder")
    agents, envs, max_steps = resolve(args)
    cores = cpu_count()
    if args.backend == "ray":
        workers, cpus = None, args.cpus_per_run or args.parallel
        threads = args.threads or cpus
    else:  # the runs apply tonic_trl/threads.py's rule themselves
        from tonic_trl.threads import default_runs
        workers, cpus = args.workers or default_runs(cores, args.parallel), None
        threads = args.threads
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    specs = []
    for env_name, env in envs:
        for agent_name, agent in agents:
            for seed in seeds:
                specs.append({"root": root, "rel": os.path.join(env_name, agent_name, str(seed)),
                              "agent": agent, "environment": env, "trainer": args.trainer,
                              "header": args.header, "parallel": args.parallel, "sequential": args.sequential,
                              "seed": seed, "name": agent_name, "environment_name": env_name,
                              "max_steps": max_steps, "threads": threads, "threads_asked": args.threads, "stamp": stamp,
                              "wandb": args.wandb, "wandb_project": args.wandb_project,
                              "wandb_entity": args.wandb_entity})
    states = [state_of(spec) for spec in specs]
    conflicts = [detail for action, detail in states if action == "conflict"]
    if conflicts:
        more = f" (and {len(conflicts) - 1} more)" if len(conflicts) > 1 else ""
        raise BadInput(conflicts[0] + more)
    return specs, states, agents, envs, seeds, workers, cpus, threads


def command_line(spec, resume):
    return f"cd {shlex.quote(spec['root'])} && {shlex.join([sys.executable, *train_arguments(spec, resume)])}"


def local_threads(requested):
    """What the summary line says of a local run's torch threads (`requested`: --threads)."""
    if requested is not None:
        return f"{requested} thread(s) (--threads)"
    from tonic_trl.threads import DEFAULT_THREADS
    return f"{DEFAULT_THREADS} thread(s) (tonic_trl/threads.py's rule)"


def main(argv=None):
    try:
        args = parser().parse_args(argv)
        specs, states, agents, envs, seeds, workers, cpus, threads = plan(args)
        ray = None
        if args.backend == "ray":
            if args.dry_run:  # no cluster needed, but say now that Ray is missing
                import_ray()
            else:
                ray = connect_ray(args.address or "auto")
    except BadInput as error:
        print(f"Error: {error}", file=sys.stderr)
        return BAD_INPUT

    if args.dry_run:
        for spec, (action, detail) in zip(specs, states):
            path = os.path.join(spec["root"], spec["rel"])
            if action == "done":
                print(f"# {path}: complete ({detail}), skipped")
                continue
            if action == "restart":
                print(f"# {path}: {detail}: it would be moved aside to {discarded_path(spec)}")
            elif action == "resume":
                print(f"# {path}: resumes {detail}")
            print(command_line(spec, action == "resume"))
        return OK

    todo = [spec for spec, (action, _) in zip(specs, states) if action != "done"]
    try:
        os.makedirs(specs[0]["root"], exist_ok=True)
    except OSError as error:
        print(f"Error: can't create --root {args.root}: {error.strerror or error}", file=sys.stderr)
        return BAD_INPUT
    counts = {action: sum(state[0] == action for state in states) for action in ("done", "resume", "restart", "new")}
    where = (f"Ray at {args.address or 'auto'}, {cpus} CPU(s) and {threads} thread(s) per run" if ray
             else f"{min(workers, max(len(todo), 1))} worker(s) of {local_threads(args.threads)}")
    print(f"Sweep of {len(agents)} agent(s) x {len(envs)} env(s) x {len(seeds)} seed(s) = {len(specs)} runs "
          f"in {specs[0]['root']}: {counts['done']} complete, {counts['resume']} to resume, "
          f"{counts['restart']} to restart, {counts['new']} new; {where}", file=sys.stderr, flush=True)
    progress = Progress(len(specs), counts["done"], "queued/running" if ray else "running")
    try:
        if todo:
            if ray:
                run_ray(ray, todo, cpus, progress)
            else:
                run_local(todo, min(workers, len(todo)), progress)
    except KeyboardInterrupt:
        progress.close()
        print("Interrupted: rerun the same command to resume the runs from their checkpoints", file=sys.stderr)
        return INTERRUPTED
    finally:
        progress.close()
        if ray is not None:
            ray.shutdown()

    print(table(specs, agents, envs, seeds, args.score))
    waited = [result for result in progress.results if result.get("waited")]
    if waited:
        print(f"{len(waited)} run(s) waited for another sweep that was running them")
    moved = [result["moved"] for result in progress.results if result.get("moved")]
    if moved:
        print(f"Moved {len(moved)} incomplete run(s) aside, under "
              f"{os.path.join(specs[0]['root'], DISCARDED, specs[0]['stamp'])} (delete them when not needed)")
    failed = [result for result in progress.results if result["status"] == "failed"]
    if failed:
        print(f"{len(failed)} of {len(specs)} runs failed (their output is in sweep.log in each run folder):")
        for result in failed:
            print(f"  {os.path.join(specs[0]['root'], result['rel'])}: {result['reason']}")
        return FAILED
    return OK


def _terminate(signum, frame):
    raise KeyboardInterrupt


if __name__ == "__main__":
    signal.signal(signal.SIGTERM, _terminate)
    sys.exit(main())
