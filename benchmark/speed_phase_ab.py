"""Update phases of two checkouts in one process (SAC, TD3 or DDPG): the fairest A/B on a shared host.

    nice -n 10 python -m benchmark.speed_phase_ab --other /tmp/13528e5 --algorithm sac --hidden 8 --batch 32 --rounds 30
    nice -n 10 python -m benchmark.speed_phase_ab --other /tmp/13528e5 --algorithm sac --rounds 12

`--other PATH` is a checkout (e.g. `git worktree add /tmp/13528e5 13528e5`; default: this
one); its `tonic_trl` package is copied into a temporary folder under another name (every
`tonic_trl` in its files renamed), so both versions live in this process. `--critics list`
(`--other-critics list`) gives this checkout's (the other's) SAC its twin critics as a plain
list of ValueOperators instead of the stacked `models.Ensemble`, with the same weights
(`speed_offpolicy.list_critics`):

    nice -n 10 python -m benchmark.speed_phase_ab --algorithm sac --other-critics list --rounds 16

`--profile N` then prints the N aten ops with the most self CPU time in one more phase of
this checkout (torch.profiler), e.g. where the time of a two-thread batch goes. Each builds the agent's default model
(hidden layers resized with `--hidden`), stores 6,000 random transitions with HalfCheetah's
sizes (17-d observations, 6-d actions) and runs Tonic's update phase (50 batches); the
phases alternate A B B A A B ..., so the host's drifts hit both alike. Reported: CPU time
per batch (median) and the other's time over this checkout's, per round, median
[quartiles] (above 1: this checkout is faster); the same of wall-clock time (what counts with
two threads, whose spinning OpenMP workers add CPU time, on a quiet host only).
"""

import argparse
import importlib
import pathlib
import shutil
import statistics
import sys
import tempfile
import time

import torch
from tensordict import TensorDict

OBSERVATION_SIZE, ACTION_SIZE, STORED = 17, 6, 6000


def copy_package(checkout, name, folder):
    target = pathlib.Path(folder) / name
    shutil.copytree(pathlib.Path(checkout) / "tonic_trl", target, ignore=shutil.ignore_patterns("__pycache__"))
    for path in target.rglob("*.py"):
        path.write_text(path.read_text().replace("tonic_trl", name))


def resized(models, hidden):
    """Patches the model builders to `hidden` units; returns the undo."""
    undo, mlp = [], models.MLP
    models.MLP = lambda in_size, sizes, *args, **kwargs: mlp(in_size, (hidden, hidden), *args, **kwargs)
    undo.append(lambda: setattr(models, "MLP", mlp))
    for name in ("GaussianPolicyHead", "ValueHead", "DeterministicPolicyHead"):
        cls = getattr(models, name)
        init = cls.__init__
        cls.__init__ = (lambda init: lambda self, in_size, *args, **kwargs: init(self, hidden, *args, **kwargs))(init)
        undo.append((lambda cls, init: lambda: setattr(cls, "__init__", init))(cls, init))
    return lambda: [step() for step in undo]


def build(package, algorithm, hidden, batch_size, critics="stacked"):
    from torchrl.data import Bounded, Composite, Unbounded

    from benchmark.speed_offpolicy import list_critics

    agents, models, replays = (importlib.import_module(f"{package}.{part}") for part in ("agents", "models", "replays"))
    undo = resized(models, hidden) if hidden != 256 else (lambda: None)
    try:
        replay = replays.Buffer(batch_size=batch_size, steps_before_batches=0, checkpoint=False)
        options = {}
        if critics == "list":
            if algorithm != "sac":
                raise SystemExit("--critics/--other-critics list: SAC only")
            default_model = importlib.import_module(f"{package}.agents.sac").default_model
            options["model"] = lambda *sizes: list_critics(default_model(*sizes))
        agent = {"sac": agents.SAC, "td3": agents.TD3, "ddpg": agents.DDPG}[algorithm](replay=replay, **options)
        agent.initialize(Composite(observation=Unbounded(shape=(OBSERVATION_SIZE,))),
                         Bounded(-1, 1, shape=(ACTION_SIZE,)), seed=0)
    finally:
        undo()
    generator = torch.Generator().manual_seed(0)
    observations = torch.randn(STORED, OBSERVATION_SIZE, generator=generator)
    flags = torch.zeros(1, STORED, 1, dtype=torch.bool)
    agent.replay.extend(TensorDict({
        "observation": observations[None], "action": torch.rand(1, STORED, ACTION_SIZE, generator=generator) * 2 - 1,
        "next": {"observation": torch.randn(1, STORED, OBSERVATION_SIZE, generator=generator),
                 "reward": torch.randn(1, STORED, 1, generator=generator), "terminated": flags, "truncated": flags}},
        batch_size=[1, STORED]))
    agent.normalizer.record(observations)
    agent.normalizer.update()
    return agent


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--other", default=str(pathlib.Path(__file__).parents[1]),
                        help="the checkout to compare with (default: this one)")
    parser.add_argument("--critics", choices=("stacked", "list"), default="stacked")
    parser.add_argument("--other-critics", choices=("stacked", "list"), default="stacked")
    parser.add_argument("--algorithm", choices=("sac", "td3", "ddpg"), default="sac")
    parser.add_argument("--rounds", type=int, default=12)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--hidden", type=int, default=256)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--profile", type=int, default=0, help="print this many ops of a profiled phase")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as folder:
        copy_package(args.other, "tonic_other", folder)
        sys.path.insert(0, folder)
        systems = {name: build(name, args.algorithm, args.hidden, args.batch, critics)
                   for name, critics in (("tonic_trl", args.critics), ("tonic_other", args.other_critics))}
        for agent in systems.values():  # warm-up: allocations and Adam state
            agent._update_phase(), agent._update_phase()
        times = {name: [] for name in systems}
        walls = {name: [] for name in systems}  # with two threads (a quiet host), the wall clock counts
        for round_ in range(args.rounds):
            for name in (systems if round_ % 2 == 0 else list(systems)[::-1]):
                start, wall = time.process_time(), time.perf_counter()
                systems[name]._update_phase()
                times[name].append((time.process_time() - start) / 50 * 1e6)
                walls[name].append((time.perf_counter() - wall) / 50 * 1e6)
        if args.profile:
            from torch.profiler import ProfilerActivity, profile

            with profile(activities=[ProfilerActivity.CPU]) as profiler:
                systems["tonic_trl"]._update_phase()
    ratios = sorted(other / mine for mine, other in zip(times["tonic_trl"], times["tonic_other"]))
    quartiles = statistics.quantiles(ratios, n=4)
    print(f"{args.algorithm}, threads {args.threads}, hidden {args.hidden}, batch {args.batch}, {args.rounds} rounds, "
          f"critics {args.critics} (this) / {args.other_critics} (other)")
    print(f"CPU us per batch (median): this checkout {statistics.median(times['tonic_trl']):.0f}, "
          f"{args.other} {statistics.median(times['tonic_other']):.0f}")
    print(f"other / this, per round: {statistics.median(ratios):.3f} [{quartiles[0]:.3f}, {quartiles[2]:.3f}]")
    wall_ratios = sorted(other / mine for mine, other in zip(walls["tonic_trl"], walls["tonic_other"]))
    wall_quartiles = statistics.quantiles(wall_ratios, n=4)
    print(f"wall-clock us per batch (median): this checkout {statistics.median(walls['tonic_trl']):.0f}, other "
          f"{statistics.median(walls['tonic_other']):.0f}; other / this, per round: "
          f"{statistics.median(wall_ratios):.3f} [{wall_quartiles[0]:.3f}, {wall_quartiles[2]:.3f}]")
    if args.profile:
        print(profiler.key_averages().table(sort_by="self_cpu_time_total", row_limit=args.profile))


if __name__ == "__main__":
    main()
