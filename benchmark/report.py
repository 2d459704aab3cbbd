"""Writes the pages of benchmark/results/ from the logs shipped in benchmark/data, so that no
number on a page can drift from its data.

    python -m benchmark.report interop            # prints the page
    python -m benchmark.report interop --write    # writes benchmark/results/interop.md

The pages: interop (here), parity (report_parity.py), the learning pages and baselines, the
index of the shipped logs (report_learning.py). A test regenerates every page and compares it
with the committed one.
"""

import argparse
import os

from benchmark import report_learning, report_parity
from benchmark.logs import DATA, first_reaching, seeds_of

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")


# The interop page: tonic_trl's losses in plain TorchRL loops (benchmark/interop.py).
INTEROP = [  # (loss, environment, target score, step budget)
    ("SAC", "Pendulum-v1", -250, 30000),
    ("TD4", "Pendulum-v1", -250, 30000),
    ("MPO", "Pendulum-v1", -250, 30000),
    ("PPO", "InvertedPendulum-v5", 950, 300000),
]
LOSS_CLASSES = {"SAC": "SACLoss", "TD4": "TD4Loss", "MPO": "MPOLoss", "PPO": "ClippedRatioLoss"}


def interop_section(loss, environment, target, budget):
    runs = seeds_of(os.path.join(DATA, environment, f"interop-{loss}"))
    lines = [f"## {LOSS_CLASSES[loss]}, {environment} (target: >= {target} within {budget:,} env steps)", ""]
    if not runs:
        return lines + ["No run is recorded yet.", ""]
    lines += ["| seed | env steps run | first eval >= target | final score | best score | commit |",
              "|---|---|---|---|---|---|"]
    met = 0
    for seed, (steps, scores, config) in runs.items():
        reached = first_reaching(steps, scores, target)
        finished = steps[-1] >= budget
        met += reached is not None and reached <= budget
        lines.append(f"| {seed} | {steps[-1]:,}{'' if finished else ' (unfinished)'} | "
                     f"{'not reached' if reached is None else f'{reached:,}'} | {scores[-1]:.1f} | "
                     f"{max(scores):.1f} | {str(config.get('commit', '?'))[:7]} |")
    lines += ["", f"{met} of {len(runs)} recorded seeds reach the target within the budget.", ""]
    return lines


def interop_page():
    lines = ["# tonic_trl's losses in plain TorchRL loops (`benchmark/interop.py`)", "",
             "Each run trains one tonic_trl loss with nothing else from tonic_trl: TorchRL's `GymEnv`",
             "(+ `DoubleToFloat`, `ActionScaling` to [-1, 1]), `Collector`, `TensorDictReplayBuffer`,",
             "`SoftUpdate` or `GAE`, and stock modules (`MLP`, `TensorDictModule`, `ProbabilisticActor`,",
             "`ValueOperator`, `AdditiveGaussianModule`). The schedule is in the script's docstring.",
             "Score: the mean return of 5 deterministic test episodes on a separate env (seed + 1000).",
             "The logs are in `benchmark/data/<env>/interop-<LOSS>/<seed>/`; this page is written from",
             "them by `python -m benchmark.report interop --write`.", "",
             "    nice -n 19 python -m benchmark.interop --loss {sac,td4,mpo,ppo} --seed {0,1,2}", "",
             "A row's commit is the code that ran (one torch thread, `nice -n 19`, on a shared 2-core AMD",
             "EPYC guest). The losses' arithmetic on these flat batches is unchanged since b59d80f, but for",
             "one detail: SACLoss now scores TorchRL's TanhNormal's latent draw (`rsample_and_log_prob`),",
             "as TorchRL does, about 5e-7 from `log_prob(a)`.", ""]
    for row in INTEROP:
        lines += interop_section(*row)
    return "\n".join(lines).rstrip() + "\n"


PAGES = {"interop": interop_page, **report_learning.PAGES, "parity": report_parity.page}


def main():
    parser = argparse.ArgumentParser(description="Writes benchmark/results pages from benchmark/data's logs.")
    parser.add_argument("pages", nargs="+", choices=sorted(PAGES), help="the pages to build, e.g. interop")
    parser.add_argument("--write", action="store_true", help="write benchmark/results/<page>.md instead of printing")
    args = parser.parse_args()
    for name in args.pages:
        page = PAGES[name]()
        if not args.write:
            print(page, end="")
            continue
        path = os.path.join(RESULTS, f"{name}.md")
        with open(path + ".tmp", "w") as file:
            file.write(page)
        os.replace(path + ".tmp", path)
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
