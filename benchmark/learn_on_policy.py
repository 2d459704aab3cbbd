"""Learning benchmark of the on-policy agents: PPO, A2C and TRPO with Tonic's defaults on
InvertedPendulum-v5, 3 seeds, 300k steps, through `python -m tonic_trl.train`.

    nice -n 10 python benchmark/learn_on_policy.py run --root /tmp/on_policy_runs

`run` trains one run at a time (seeds interleaved across agents, one thread each) in
ROOT/InvertedPendulum-v5/AGENT/SEED and skips runs that already finished. The shipped runs'
`log.csv` and `config.yaml` are in benchmark/data; `python -m benchmark.report
learning_on_policy --write` writes their page.
"""

import argparse
import os
import sys

from train_runs import train

ENVIRONMENT = "tonic_trl.envs.Gym('InvertedPendulum-v5')"
TRAINER = "tonic_trl.Trainer(steps=300000, epoch_steps=20000, save_steps=300000, show_progress=False)"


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


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=("run",))
    parser.add_argument("--root", default="/tmp/on_policy_runs")
    parser.add_argument("--agents", nargs="+", default=["PPO", "A2C", "TRPO"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    args = parser.parse_args()
    run(args.root, args.agents, args.seeds)


if __name__ == "__main__":
    main()
