"""The shipped logs of benchmark/data and the statistics the results pages compute from them.

A run folder is `<env>/<system>/<seed>/` with a `log.csv` (tonic_trl's, Tonic's or an SB3 run's
columns) and, for tonic_trl and Tonic runs, the `config.yaml` that made it. The IQM and its
bootstrap CI are `tonic_trl.plot`'s, so a page gives what `python -m tonic_trl.plot --summary
--statistic iqm --interval ci` gives for seeds logged at the same steps.
"""

import csv
import glob
import itertools
import os

import numpy as np
import yaml

from tonic_trl.plot import bootstrap_ci, iqm

DATA = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data")
SCORE, STEPS = "test/episode_score/mean", "train/steps"


def read_columns(path, *names):
    """{name: list of floats} of a log.csv's columns (rows where the column is empty left out)."""
    with open(path) as file:
        rows = list(csv.DictReader(file))
    return {name: [float(row[name]) for row in rows if row.get(name) not in (None, "")] for name in names}


def read_log(path):
    """A log.csv's (steps, scores) columns, as lists."""
    columns = read_columns(path, STEPS, SCORE)
    return [int(step) for step in columns[STEPS]], columns[SCORE]


def seeds_of(folder):
    """{seed: (steps, scores, config)} of a run folder's seeds, in seed order; config is {} for a
    run without a config.yaml (SB3's)."""
    runs = {}
    for log in sorted(glob.glob(os.path.join(folder, "*", "log.csv")), key=lambda path: int(path.split(os.sep)[-2])):
        seed = int(log.split(os.sep)[-2])
        config_path = os.path.join(os.path.dirname(log), "config.yaml")
        config = {}
        if os.path.exists(config_path):
            with open(config_path) as file:
                config = yaml.safe_load(file)
        runs[seed] = (*read_log(log), config)
    return runs


def column_of(env, system, seed, name):
    return read_columns(os.path.join(DATA, env, system, str(seed), "log.csv"), name)[name]


def first_reaching(steps, scores, target):
    return next((step for step, score in zip(steps, scores) if score >= target), None)


def finals(runs):
    """Each seed's last score, in seed order."""
    return np.array([scores[-1] for _, scores in runs.values()])


def summary(values):
    """Mean and IQM of the values with their 95% bootstrap CIs (over seeds), as plot's --summary."""
    values = np.asarray(values, dtype=float)
    return {"n": len(values), "mean": values.mean(), "mean_ci": tuple(bootstrap_ci(values, "mean")),
            "iqm": iqm(values), "iqm_ci": tuple(bootstrap_ci(values, "iqm"))}


def failed(values):
    """The indices of the values under half the best one: a seed that did not learn. Only for tasks
    whose scores are positive (half of a negative best is no threshold)."""
    best = max(values)
    if best <= 0:
        raise ValueError(f"failed seeds need a positive best score, not {best}")
    return [index for index, value in enumerate(values) if value < best / 2]


def parity(ours, theirs):
    """The parity rule on two summaries: our IQM at least theirs minus 5%, or the IQM CIs overlap.
    Returns the verdict as words."""
    if ours["iqm"] >= theirs["iqm"]:
        return "met: IQM above Tonic's"
    if ours["iqm"] >= theirs["iqm"] - 0.05 * abs(theirs["iqm"]):
        return "met: IQM within 5% of Tonic's"
    overlap = ours["iqm_ci"][1] >= theirs["iqm_ci"][0] and theirs["iqm_ci"][1] >= ours["iqm_ci"][0]
    return "met: the IQMs' CIs overlap" if overlap else "missed"


def pairs_ahead(ours, theirs):
    """How many of the (ours, theirs) pairs of values have theirs ahead."""
    return sum(their > our for our in ours for their in theirs)


def rank_sum_p(ours, theirs):
    """Exact one-sided p-value that `ours` is not above `theirs` (Mann-Whitney, no ties): the share of
    the ways to split the pooled values into groups of these sizes whose `theirs` group is ahead in
    at most as many pairs as observed."""
    pooled, size = list(ours) + list(theirs), len(ours)
    observed = pairs_ahead(ours, theirs)
    splits = list(itertools.combinations(range(len(pooled)), size))
    at_most = sum(pairs_ahead([pooled[i] for i in split], [pooled[i] for i in range(len(pooled)) if i not in split])
                  <= observed for split in splits)
    return at_most / len(splits)


def number(value):
    """A score as the pages write it: thousands separated, no decimals from 100 on."""
    return f"{value:,.0f}" if abs(value) >= 100 else f"{value:,.1f}"


def interval(low, high):
    return f"[{number(low)}, {number(high)}]"
