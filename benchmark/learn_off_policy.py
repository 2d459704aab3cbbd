"""Learning benchmark of the off-policy deterministic agents (DDPG, TD3, D4PG, TD4).

    python benchmark/learn_off_policy.py run [--root /tmp/runs/learn_off_policy] [--only pendulum|cartpole]

`run` trains every (task, agent, seed) one after the other with `python -m tonic_trl.train`
at nice 10 and one torch thread, skipping runs whose log already reaches the last step. The
shipped runs are in benchmark/data; `python -m benchmark.report learning_off_policy --write`
writes their page.

- Pendulum-v1, 30k steps, 3 seeds, a short schedule: the first update phase at 1,000
  steps and uniform actions until 1,000 steps (instead of Tonic's 10,000 and 20,000).
  Target: a mean test score >= -250.
- dm_control cartpole-swingup, 150k steps, Tonic's default schedule, D4PG (5 seeds, the
  parity runs of issue 17), D4PG with prioritized replay (D4PG-PER, seed 0) and TD4 (3
  seeds). Target: >= 700.
"""

import argparse
import csv
import os
import subprocess
import sys

SHORT = ("replay=tonic_trl.replays.Buffer(steps_before_batches=1000{extra}), "
         "exploration=tonic_trl.explorations.NormalActionNoise(start_steps=1000)")
TASKS = {
    "pendulum": dict(environment="tonic_trl.envs.Gym('Pendulum-v1')", name="Pendulum-v1", steps=30000,
                     epoch_steps=2000, seeds=dict.fromkeys(("DDPG", "TD3", "D4PG", "TD4"), (0, 1, 2)),
                     short=True, target=-250),
    "cartpole": dict(environment="tonic_trl.envs.ControlSuite('cartpole-swingup')", name="cartpole-swingup",
                     steps=150000, epoch_steps=10000,
                     seeds={"D4PG": (0, 1, 2, 3, 4), "D4PG-PER": (0,), "TD4": (0, 1, 2)},
                     short=False, target=700),
}
HEADER = "import torch; torch.set_num_threads(1)"
# Labelled variants (issue 14): D4PG with prioritized replay, as in the D4PG paper.
VARIANTS = {"D4PG-PER": "tonic_trl.agents.D4PG(replay=tonic_trl.replays.Buffer(return_steps=5, "
                        "sampler=tonic_trl.replays.PrioritizedSampler(int(1e6), alpha=0.6, beta=0.4)))"}


def agent_expression(agent, short):
    if agent in VARIANTS:
        return VARIANTS[agent]
    if not short:
        return f"tonic_trl.agents.{agent}()"
    extra = ", return_steps=5" if agent in ("D4PG", "TD4") else ""
    return f"tonic_trl.agents.{agent}({SHORT.format(extra=extra)})"


def command(task, agent, seed):
    spec = TASKS[task]
    trainer = (f"tonic_trl.Trainer(steps={spec['steps']}, epoch_steps={spec['epoch_steps']}, "
               f"save_steps={spec['steps']}, show_progress=False)")
    return ["nice", "-n", "10", sys.executable, "-m", "tonic_trl.train", "--header", HEADER,
            "--agent", agent_expression(agent, spec["short"]), "--environment", spec["environment"],
            "--trainer", trainer, "--seed", str(seed), "--name", agent]


def read_log(path):
    try:
        with open(os.path.join(path, "log.csv"), newline="") as file:
            return list(csv.DictReader(file))
    except FileNotFoundError:
        return []


def runs(only=None):
    for task, spec in TASKS.items():
        if only in (None, task):
            for agent, seeds in spec["seeds"].items():
                for seed in seeds:
                    yield task, agent, seed, os.path.join(spec["name"], agent, str(seed))


def run(root, only):
    os.makedirs(root, exist_ok=True)
    for task, agent, seed, path in runs(only):
        rows = read_log(os.path.join(root, path))
        if rows and float(rows[-1]["train/steps"]) >= TASKS[task]["steps"]:
            continue
        if rows or os.path.exists(os.path.join(root, path)):
            subprocess.run(["rm", "-rf", os.path.join(root, path)], check=True)
        print(" ".join(repr(part) if " " in part else part for part in command(task, agent, seed)), flush=True)
        with open(os.path.join(root, f"{task}-{agent}-{seed}.out"), "w") as out:
            subprocess.run(command(task, agent, seed), cwd=root, stdout=out, stderr=subprocess.STDOUT, check=False)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=["run"])
    parser.add_argument("--root", default="/tmp/runs/learn_off_policy")
    parser.add_argument("--only", choices=list(TASKS))
    args = parser.parse_args()
    run(args.root, args.only)
