"""Learning benchmark of the on-policy agents: PPO, A2C and TRPO with Tonic's defaults on
InvertedPendulum-v5, 3 seeds, 300k steps, through `python -m tonic_trl.train`.

    nice -n 10 python benchmark/learn_on_policy.py run --root /tmp/on_policy_runs
    python benchmark/learn_on_policy.py report --root /tmp/on_policy_runs \
        --output benchmark/results/learning_on_policy.md

`run` trains one run at a time (seeds interleaved across agents, one thread each) in
ROOT/InvertedPendulum-v5/AGENT/SEED and skips runs that already finished. `report`
writes the per-epoch test scores (the mean of 5 sampled test episodes) as tables.
"""

import argparse
import csv
import os
import sys

from train_runs import train

ENVIRONMENT = "tonic_trl.envs.Gym('InvertedPendulum-v5')"
TRAINER = "tonic_trl.Trainer(steps=300000, epoch_steps=20000, save_steps=300000, show_progress=False)"
TARGET = 950


def run_path(root, agent, seed):
    return os.path.join(root, "InvertedPendulum-v5", agent, str(seed))


def command(agent, seed):
    return [sys.executable, "-m", "tonic_trl.train", "--agent", f"tonic_trl.agents.{agent}()",
            "--environment", ENVIRONMENT, "--trainer", TRAINER, "--seed", str(seed)]


def run(root, agents, seeds):
    os.makedirs(root, exist_ok=True)
    for seed in seeds:
        for agent in agents:
            train(root, run_path(root, agent, seed), command(agent, seed), f"{agent}-{seed}.out")


def read_scores(path):
    """(steps, test score mean, train seconds) per epoch of a run's log.csv."""
    with open(os.path.join(path, "log.csv"), newline="") as file:
        rows = list(csv.DictReader(file))
    return [(int(float(row["train/steps"])), float(row["test/episode_score/mean"]),
             float(row["train/seconds"])) for row in rows]


def report(root, agents, seeds, output):
    lines = ["# On-policy learning: InvertedPendulum-v5", "",
             "Tonic's defaults for every agent (Segment 4096, 80 iterations, lambda 0.97, gamma 0.99, "
             "MLP(64, 64, tanh), Adam 3e-4 / 1e-3, MeanStd), with a shorter trainer:",
             f"`{TRAINER}`, 5 sampled test episodes per epoch. Each cell is the mean test score "
             f"of one epoch (max 1000); the target is a mean >= {TARGET}.", "",
             "Command (one run at a time, one thread each, on the 2-core CPU box):", "",
             "```", "nice -n 10 python benchmark/learn_on_policy.py run --root /tmp/on_policy_runs",
             "python benchmark/learn_on_policy.py report --root /tmp/on_policy_runs "
             "--output benchmark/results/learning_on_policy.md", "```", "",
             "Each run is `OMP_NUM_THREADS=1 python -m tonic_trl.train --agent \"tonic_trl.agents.AGENT()\" "
             f"--environment \"{ENVIRONMENT}\" --trainer \"{TRAINER}\" --seed SEED` in ROOT.", ""]
    summary = ["## Summary", "",
               "| agent | first epoch with the seed mean >= 950 | best seed mean | final seed mean | "
               "seeds that reached 950 | minutes per run |", "|---|---|---|---|---|---|"]
    tables = []
    for agent in agents:
        runs = {seed: read_scores(run_path(root, agent, seed)) for seed in seeds
                if os.path.isfile(os.path.join(run_path(root, agent, seed), "log.csv"))}
        if not runs:
            continue
        length = min(len(scores) for scores in runs.values())
        steps = [runs[next(iter(runs))][index][0] for index in range(length)]
        means = [sum(runs[seed][index][1] for seed in runs) / len(runs) for index in range(length)]
        first = next((step for step, mean in zip(steps, means) if mean >= TARGET), None)
        reached = [seed for seed in runs if any(score >= TARGET for _, score, _ in runs[seed])]
        minutes = sum(scores[-1][2] for scores in runs.values()) / len(runs) / 60
        summary.append(f"| {agent} | {first if first is not None else 'not reached'} | {max(means):.1f} | "
                       f"{means[-1]:.1f} | {len(reached)}/{len(runs)} | {minutes:.1f} |")
        tables += [f"## {agent}", "", "| steps | " + " | ".join(f"seed {seed}" for seed in runs) + " | mean |",
                   "|---" * (len(runs) + 2) + "|"]
        for index in range(length):
            cells = " | ".join(f"{runs[seed][index][1]:.1f}" for seed in runs)
            tables.append(f"| {steps[index]} | {cells} | {means[index]:.1f} |")
        tables.append("")
    text = "\n".join(lines + summary + [""] + tables)
    if output:
        with open(output, "w") as file:
            file.write(text)
    print(text)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=("run", "report"))
    parser.add_argument("--root", default="/tmp/on_policy_runs")
    parser.add_argument("--agents", nargs="+", default=["PPO", "A2C", "TRPO"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--output")
    args = parser.parse_args()
    if args.action == "run":
        run(args.root, args.agents, args.seeds)
    else:
        report(args.root, args.agents, args.seeds, args.output)


if __name__ == "__main__":
    main()
