"""Training curves from log.csv files, in plain numpy: loading the runs (env/agent/seed/log.csv)
and the baselines, smoothing and cutting them, aligning the seeds of an agent, aggregating them
(mean or IQM, with min/max, pooled std or bootstrap CI bands) and the final scores' summary.
`tonic_trl.plot` draws them; bad input is a UserError, which the scripts print as one line."""

import csv
import dataclasses
import math
import os
import re
from pathlib import Path

import numpy as np

from tonic_trl.cli import UserError, report

__all__ = ["Run", "find_logs", "read_csv", "resolve_y", "load_runs", "load_baselines", "plotted_agents_baselines",
           "merge_baselines", "smooth", "prepare", "stopped_early", "align", "iqm", "STATISTICS", "bootstrap_ci",
           "aggregate", "build", "summarize", "summary_markdown", "write_summary_csv", "BOOTSTRAP_SAMPLES",
           "BOOTSTRAP_SEED"]

BOOTSTRAP_SAMPLES = 2000
BOOTSTRAP_SEED = 0  # a fixed seed, so intervals are the same at every run


@dataclasses.dataclass
class Run:
    env: str
    agent: str
    seed: str
    x: np.ndarray
    y: np.ndarray
    std: np.ndarray = None  # the within-seed std of y, when the log has one
    path: str = ""
    origin: str = ""  # the environment the data came from (differs from env for matched baselines)
    baseline: bool = False  # from --baselines_source, drawn lighter and dashed


# ---------------------------------------------------------------- loading

def find_logs(paths):
    """The log.csv files under `paths` (folders are searched recursively, hidden ones skipped)."""
    found = {}
    for path in paths:
        if os.path.isfile(path):
            if os.path.basename(path) != "log.csv":
                raise UserError(f"not a log.csv file: {path}")
            found.setdefault(os.path.realpath(path), os.path.abspath(path))
        elif os.path.isdir(path):
            for root, folders, names in os.walk(path):
                folders[:] = sorted(f for f in folders if not f.startswith("."))  # .git, .sweep
                if "log.csv" in names:
                    file = os.path.join(root, "log.csv")
                    found.setdefault(os.path.realpath(file), os.path.abspath(file))
        else:
            raise UserError(f"path not found: {path}")
    if not found:
        raise UserError("no log.csv found under " + ", ".join(os.path.abspath(p) for p in paths))
    return sorted(found.values())


def read_csv(path):
    """Columns of a log.csv as float arrays; empty cells (and Tonic's `None`) become NaN."""
    with open(path, newline="") as file:
        rows = list(csv.reader(file))
    if not rows:
        return {}
    header = rows[0]
    body = [row for row in rows[1:] if len(row) == len(header)]  # a partial last line is skipped

    def number(cell):
        try:
            return float(cell)
        except ValueError:
            return math.nan
    return {key: np.array([number(row[i]) for row in body]) for i, key in enumerate(header)}


def _available(columns):
    # Stats columns are listed as the y_axis names that select them (test/episode_score).
    return ", ".join(sorted({re.sub(r"/(mean|std|min|max|size)$", "", key) for key in columns})) or "(none)"


def resolve_y(columns, y_axis, path=""):
    """Tonic's rule: `y` as is (with `y/std` if y ends in /mean), else `y/mean` and `y/std`."""
    if y_axis in columns:
        std = y_axis[:-len("mean")] + "std" if y_axis.endswith("/mean") else None
    elif y_axis + "/mean" in columns:
        y_axis, std = y_axis + "/mean", y_axis + "/std"
    else:
        raise UserError(f"y column {y_axis!r} not in {path}; available: {_available(columns)}")
    return y_axis, std if std in columns else None


def load_runs(paths, x_axis="train/steps", y_axis="test/episode_score"):
    """One Run per log.csv under `paths`; env, agent and seed are its last three folders."""
    runs = []
    for path in find_logs(paths):
        columns = read_csv(path)
        if not columns or not len(next(iter(columns.values()))):
            report("Warning", f"skipping {path}: no rows yet")
            continue
        if x_axis not in columns:
            raise UserError(f"x column {x_axis!r} not in {path}; available: {_available(columns)}")
        y_key, std_key = resolve_y(columns, y_axis, path)
        x, y = columns[x_axis], columns[y_key]
        keep = ~(np.isnan(x) | np.isnan(y))  # e.g. train/episode_score before any episode ended
        std = None if std_key is None else np.nan_to_num(columns[std_key][keep])
        x, y = x[keep], y[keep]
        if not len(x):
            report("Warning", f"skipping {path}: no values for {y_key!r}")
            continue
        if np.any(np.diff(x) <= 0):
            report("Warning", f"skipping {path}: {x_axis} is not strictly increasing")
            continue
        env, agent, seed = (["?"] * 3 + list(Path(path).parent.parts[1:]))[-3:]
        runs.append(Run(env, agent, seed, x, y, std, path, env))
    if not runs:
        raise UserError("no usable runs under " + ", ".join(os.path.abspath(p) for p in paths))
    return runs


def _version(env):
    match = re.search(r"-v(\d+)$", env)
    return (env[:match.start()], int(match.group(1))) if match else (env, -1)


def load_baselines(names, source, x_axis, y_axis):
    if not os.path.isdir(source):
        raise UserError(f"baselines source not found: {source} (pass --baselines_source FOLDER "
                        "holding env/agent/seed/log.csv files)")
    runs = load_runs([str(source)], x_axis, y_axis)
    agents = sorted({run.agent for run in runs}, key=str.lower)
    if names != ["all"]:
        missing = [name for name in names if name not in agents]
        if missing:
            raise UserError(f"baselines {', '.join(missing)} not in {source}; available: {', '.join(agents)}")
        runs = [run for run in runs if run.agent in names]
    return runs


def plotted_agents_baselines(runs, baselines, source=""):
    """What `--baselines all` draws next to runs: the baselines of the agents plotted (same
    name); a warning line when there are none."""
    agents = {run.agent for run in runs}
    chosen = [run for run in baselines if run.agent in agents]
    if runs and not chosen:
        available = ", ".join(sorted({run.agent for run in baselines}, key=str.lower))
        report("Warning", f"no baselines of {', '.join(sorted(agents, key=str.lower))} in {source or 'the source'}; "
                          f"name some with --baselines NAMES (available: {available})")
    return chosen


def merge_baselines(runs, baselines):
    """Tonic's rule: with runs, only their envs get baselines; a clashing name gets ' (baseline)'.

    A baseline env matches exactly, or else by name without version (Hopper-v4 data in a
    Hopper-v5 subplot, the latest such version), which build() then warns about."""
    baselines = [dataclasses.replace(run, baseline=True) for run in baselines]
    if not runs:
        return baselines
    agents, envs = {run.agent for run in runs}, sorted({run.env for run in runs})
    source_envs = {run.env for run in baselines}
    target = {}  # baseline env -> the subplots it goes to
    for env in envs:
        same_base = [e for e in source_envs if _version(e)[0] == _version(env)[0]]
        if env in source_envs:
            target.setdefault(env, []).append(env)
        elif same_base:
            target.setdefault(max(same_base, key=lambda e: _version(e)[1]), []).append(env)
    if not target:
        report("Warning", f"no baseline data for {', '.join(envs)} in the baselines source")
    merged = list(runs)
    for run in baselines:
        agent = run.agent + " (baseline)" if run.agent in agents else run.agent
        merged += [dataclasses.replace(run, env=env, agent=agent) for env in target.get(run.env, [])]
    return merged


# ---------------------------------------------------------------- aggregation

def smooth(values, window):
    """Tonic's moving average: same length, edge-corrected, window capped at the length."""
    values = np.asarray(values, dtype=float)
    window = min(int(window), len(values))
    if window <= 1:
        return values
    kernel = np.ones(window)
    return np.convolve(values, kernel, "same") / np.convolve(np.ones(len(values)), kernel, "same")


def prepare(runs, window=1, min_final_x=None, x_max=None, x_min=None):
    """Tonic's order: skip runs whose final x is below min_final_x (`x_min`, Tonic's name for
    it, still works), smooth, then cut at the first x > x_max."""
    min_final_x = x_min if min_final_x is None else min_final_x
    prepared = []
    for run in runs:
        if min_final_x is not None and run.x[-1] < min_final_x:
            continue
        length = len(run.x) if x_max is None else int(np.searchsorted(run.x, x_max, side="right"))
        if length:
            std = None if run.std is None else smooth(run.std, window)[:length]
            prepared.append(dataclasses.replace(run, x=run.x[:length], y=smooth(run.y, window)[:length], std=std))
    return prepared


def _seed_order(seed):
    return (0, int(seed), "") if seed.isdigit() else (1, 0, seed)


def stopped_early(runs):
    """The seeds of one (env, agent) whose last row comes more than one logging interval (the
    longest seed's median one) before the longest seed's: an interrupted run, which would cut
    every seed's curve to its length."""
    longest = max(runs, key=lambda run: run.x[-1])
    interval = float(np.median(np.diff(longest.x))) if len(longest.x) > 1 else 0.0
    return [run for run in runs if run.x[-1] < longest.x[-1] - interval]


def align(runs):
    """Puts the seeds of one (env, agent) on a common x grid.

    The grid is the x values inside the range all seeds cover, taken from the most
    common x sequence (then the longest). Seeds logged elsewhere are linearly interpolated
    onto it (`interpolated` is then True). With identical x this is Tonic's cut to the
    shortest seed (build() leaves out the seeds that stopped early first)."""
    runs = sorted(runs, key=lambda run: _seed_order(run.seed))
    start, end = max(run.x[0] for run in runs), min(run.x[-1] for run in runs)
    if start > end:
        raise UserError(f"the seeds of {runs[0].env}/{runs[0].agent} share no x range")
    inside = [run.x[(run.x >= start) & (run.x <= end)] for run in runs]
    grid = max(inside, key=lambda x: (sum(np.array_equal(x, other) for other in inside), len(x)))
    same = all(np.array_equal(x, grid) for x in inside)
    ys = np.stack([np.interp(grid, run.x, run.y) for run in runs])
    stds = None
    if all(run.std is not None for run in runs):
        stds = np.stack([np.interp(grid, run.x, run.std) for run in runs])
    return {"x": grid, "y": ys, "std": stds, "seeds": [run.seed for run in runs], "interpolated": not same}


def iqm(values, axis=0):
    """Interquartile mean: the mean after cutting int(n / 4) values at each end, as
    scipy.stats.trim_mean(values, 0.25) (which rliable uses). With 3 seeds it is the mean."""
    values = np.sort(np.asarray(values, dtype=float), axis=axis)
    n = values.shape[axis]
    cut = int(0.25 * n)
    return np.take(values, np.arange(cut, n - cut), axis=axis).mean(axis=axis)


STATISTICS = {"mean": np.mean, "iqm": iqm}


def bootstrap_ci(values, statistic="mean", confidence=0.95, samples=BOOTSTRAP_SAMPLES, seed=BOOTSTRAP_SEED):
    """Percentile bootstrap CI of `statistic` over axis 0 (seeds), resampling whole seeds."""
    values = np.asarray(values, dtype=float)
    function = STATISTICS[statistic] if isinstance(statistic, str) else statistic
    rng = np.random.default_rng(seed)
    draws = []
    for start in range(0, samples, 256):  # in chunks, to bound memory for long curves
        indices = rng.integers(0, len(values), size=(min(256, samples - start), len(values)))
        draws.append(function(values[indices], axis=1))
    tail = (1 - confidence) / 2
    low, high = np.quantile(np.concatenate(draws), [tail, 1 - tail], axis=0)
    return low, high


def aggregate(aligned, statistic="mean", interval="bounds", samples=BOOTSTRAP_SAMPLES, seed=BOOTSTRAP_SEED):
    """The curve and band of one (env, agent) from align()'s output.

    `y` is the mean or IQM across seeds. The band (`low`, `high`, None for 'none'):
    'bounds' min/max across seeds, 'std' y ± the pooled std (Tonic's sqrt of the mean
    within-seed variance plus the variance of the seed means), 'ci' a bootstrap 95% CI."""
    if statistic not in STATISTICS or interval not in ("bounds", "std", "ci", "none"):
        raise ValueError(f"unknown statistic {statistic!r} or interval {interval!r}")
    ys = np.asarray(aligned["y"], dtype=float)
    within = 0.0 if aligned.get("std") is None else np.mean(np.square(aligned["std"]), axis=0)
    pooled = np.sqrt(within + ys.var(axis=0))
    center = STATISTICS[statistic](ys, axis=0)
    low = high = None
    if interval == "bounds":
        low, high = ys.min(axis=0), ys.max(axis=0)
    elif interval == "std":
        low, high = center - pooled, center + pooled
    elif interval == "ci":
        low, high = bootstrap_ci(ys, statistic, samples=samples, seed=seed)
    return {"x": np.asarray(aligned["x"], dtype=float), "y": center, "low": low, "high": high,
            "mean": ys.mean(axis=0), "std": pooled, "min": ys.min(axis=0), "max": ys.max(axis=0),
            "per_seed": ys, "n": len(ys), "interpolated": bool(aligned.get("interpolated", False))}


def build(runs, statistic="mean", interval="bounds"):
    """{env: {agent: aggregate(...)}} sorted case-insensitively, plus the notes for the figure."""
    groups = {}
    for run in runs:
        groups.setdefault(run.env, {}).setdefault(run.agent, []).append(run)
    curves, interpolated, notes = {}, [], []
    for env in sorted(groups, key=str.lower):
        origins = sorted({run.origin or run.env for runs in groups[env].values() for run in runs})
        if len(origins) > 1:
            notes.append(f"{env} mixes environment versions {', '.join(origins)}.")
            report("Warning", f"subplot {env} mixes environment versions {', '.join(origins)}: "
                              "scores may not be comparable")
        for agent in sorted(groups[env], key=str.lower):
            seeds = groups[env][agent]
            short = stopped_early(seeds)
            if short:
                seeds = [run for run in seeds if run not in short]
                report("Warning", f"{env}/{agent}: left out seed(s) {', '.join(run.seed for run in short)}, which "
                                  f"stop at {', '.join(f'{run.x[-1]:g}' for run in short)}, before the other seeds "
                                  f"(to {max(run.x[-1] for run in seeds):g})")
            aligned = align(seeds)
            if aligned["interpolated"]:
                interpolated.append(f"{env}/{agent}")
                report("Note", f"{env}/{agent}: seeds were logged at different x; aligned by linear "
                               f"interpolation onto {len(aligned['x'])} common points in "
                               f"[{aligned['x'][0]:g}, {aligned['x'][-1]:g}]")
            curves.setdefault(env, {})[agent] = dict(aggregate(aligned, statistic, interval),
                                                     baseline=all(run.baseline for run in seeds))
    if interpolated:
        shown = ", ".join(interpolated[:6]) + (f" and {len(interpolated) - 6} more" if len(interpolated) > 6 else "")
        notes.insert(0, f"Seeds logged at different x were linearly interpolated onto a common grid: {shown}.")
    return curves, notes


def summarize(curves, samples=BOOTSTRAP_SAMPLES, seed=BOOTSTRAP_SEED):
    """Per env and agent, the final point of the curves: mean and IQM with bootstrap 95% CIs."""
    rows = []
    for env, agents in curves.items():
        for agent, curve in agents.items():
            final = curve["per_seed"][:, -1]
            low, high = bootstrap_ci(final, "mean", samples=samples, seed=seed)
            iqm_low, iqm_high = bootstrap_ci(final, "iqm", samples=samples, seed=seed)
            rows.append({"env": env, "agent": agent, "seeds": len(final), "x": float(curve["x"][-1]),
                         "mean": float(final.mean()), "ci_low": float(low), "ci_high": float(high),
                         "iqm": float(iqm(final)), "iqm_ci_low": float(iqm_low), "iqm_ci_high": float(iqm_high)})
    return rows


def _number(value):
    return f"{value:,.1f}" if abs(value) >= 10 else f"{value:.3g}"


def summary_markdown(rows, x_name="x"):
    lines = [f"| env | agent | seeds | final {x_name} | mean [95% CI] | IQM [95% CI] |",
             "|---|---|---:|---:|---|---|"]
    for row in rows:
        lines.append(f"| {row['env']} | {row['agent']} | {row['seeds']} | {row['x']:,.0f} | "
                     f"{_number(row['mean'])} [{_number(row['ci_low'])}, {_number(row['ci_high'])}] | "
                     f"{_number(row['iqm'])} [{_number(row['iqm_ci_low'])}, {_number(row['iqm_ci_high'])}] |")
    return "\n".join(lines)


def write_summary_csv(rows, path):
    with open(path, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=list(rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
