"""Plots training curves: `python -m tonic_trl.plot --paths RUNS ...`.

Run folders follow `env/agent/seed/log.csv`: one subplot per environment, each agent
aggregated across its seeds, with a shared legend below. As in Tonic, plus: seeds
logged at different x are aligned by interpolation (and the plot says so), bootstrap
confidence intervals (`--interval ci`), the interquartile mean (`--statistic iqm`) and
a `--summary` table. The aggregation is plain numpy (load_runs, prepare, align,
aggregate, iqm, bootstrap_ci, summarize); matplotlib is only imported to draw.
"""

import argparse
import csv
import dataclasses
import math
import os
import re
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

DEFAULT_BASELINES = Path(__file__).resolve().parent.parent / "benchmark" / "data"
BOOTSTRAP_SAMPLES = 2000
BOOTSTRAP_SEED = 0  # a fixed seed, so intervals are the same at every run
NON_INTERACTIVE = {"agg", "cairo", "pdf", "pgf", "ps", "svg", "template"}


class PlotError(Exception):
    """Bad input: main() prints it as one `Error: ...` line and exits with code 2."""


def report(kind, message):
    # Notes and warnings go to stderr, so stdout carries only the --summary table.
    print(f"{kind}: {message}", file=sys.stderr, flush=True)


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
                raise PlotError(f"not a log.csv file: {path}")
            found.setdefault(os.path.realpath(path), os.path.abspath(path))
        elif os.path.isdir(path):
            for root, folders, names in os.walk(path):
                folders[:] = sorted(f for f in folders if not f.startswith("."))  # .git, .sweep
                if "log.csv" in names:
                    file = os.path.join(root, "log.csv")
                    found.setdefault(os.path.realpath(file), os.path.abspath(file))
        else:
            raise PlotError(f"path not found: {path}")
    if not found:
        raise PlotError("no log.csv found under " + ", ".join(os.path.abspath(p) for p in paths))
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
        raise PlotError(f"y column {y_axis!r} not in {path}; available: {_available(columns)}")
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
            raise PlotError(f"x column {x_axis!r} not in {path}; available: {_available(columns)}")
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
        raise PlotError("no usable runs under " + ", ".join(os.path.abspath(p) for p in paths))
    return runs


def _version(env):
    match = re.search(r"-v(\d+)$", env)
    return (env[:match.start()], int(match.group(1))) if match else (env, -1)


def load_baselines(names, source, x_axis, y_axis):
    if not os.path.isdir(source):
        raise PlotError(f"baselines source not found: {source} (pass --baselines_source FOLDER "
                        "holding env/agent/seed/log.csv files)")
    runs = load_runs([str(source)], x_axis, y_axis)
    agents = sorted({run.agent for run in runs}, key=str.lower)
    if names != ["all"]:
        missing = [name for name in names if name not in agents]
        if missing:
            raise PlotError(f"baselines {', '.join(missing)} not in {source}; available: {', '.join(agents)}")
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
        raise PlotError(f"the seeds of {runs[0].env}/{runs[0].agent} share no x range")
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


# ---------------------------------------------------------------- drawing

def choose_backend(requested=None):
    """Uses `requested`, else Agg on Linux without a display; True if it can show windows."""
    import matplotlib
    if requested:
        matplotlib.use(requested)
    elif (sys.platform.startswith("linux") and not os.environ.get("MPLBACKEND")
          and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))):
        matplotlib.use("Agg")
    backend = matplotlib.get_backend().lower()
    return backend not in NON_INTERACTIVE and "inline" not in backend


def agent_colors(agents, cmap=None):
    """A colour per agent, each of its own hue, in the order given (the first get tab10's
    strongest): tab10 up to 10 agents, else hues evenly spaced around the colour wheel (not
    tab20, whose colours come in pairs of one hue)."""
    import matplotlib
    name = cmap or ("tab10" if len(agents) <= 10 else "hsv")
    try:
        colormap = matplotlib.colormaps[name]
    except KeyError:
        raise PlotError(f"unknown colormap {name!r}") from None
    listed = isinstance(colormap, matplotlib.colors.ListedColormap) and colormap.N >= len(agents)
    if listed:
        return {agent: colormap(i) for i, agent in enumerate(agents)}
    if name == "hsv":  # a cyclic map: its two ends are both red
        return {agent: colormap(i / len(agents)) for i, agent in enumerate(agents)}
    return {agent: colormap(i / max(len(agents) - 1, 1)) for i, agent in enumerate(agents)}


# The user's runs in solid strong lines, baselines lighter and dashed (line and band styles).
STYLES = {False: {"line": {"lw": 2.2, "ls": "-", "alpha": 1.0}, "band": 0.15},
          True: {"line": {"lw": 1.6, "ls": "--", "alpha": 0.65}, "band": 0.06}}


def _legend_columns(fig, handles, labels, options):
    # The most columns whose legend fits in the figure's width, then evened out over the
    # rows that needs (10 labels in 9 columns become 2 rows of 5).
    for columns in range(len(labels), 0, -1):
        legend = fig.legend(handles, labels, ncol=columns, **options)
        width = legend.get_window_extent().width
        legend.remove()
        if width <= 0.96 * fig.bbox.width or columns == 1:
            return math.ceil(len(labels) / math.ceil(len(labels) / columns))


def draw(fig, curves, notes, args):
    from matplotlib.lines import Line2D
    from matplotlib.ticker import StrMethodFormatter
    fig.clf()
    envs = list(curves)
    columns = min(args.columns or math.ceil(math.sqrt(len(envs))), len(envs))
    rows = math.ceil(len(envs) / columns)
    width = columns * 6
    fig.set_size_inches(width, rows * 5)
    baseline = {agent: curve["baseline"] for env in envs for agent, curve in curves[env].items()}
    agents = sorted(baseline, key=lambda agent: (baseline[agent], agent.lower()))  # the user's runs first
    colors = agent_colors(agents, args.cmap)
    x_label = args.x_label or ("Steps" if args.x_axis == "train/steps" else args.x_axis)
    y_label = args.y_label or ("Score" if args.y_axis == "test/episode_score" else args.y_axis)
    axes = fig.subplots(rows, columns, squeeze=False).ravel()
    for ax in axes[len(envs):]:
        ax.remove()  # no empty cells in the grid
    for ax, env in zip(axes, envs):
        for agent, curve in curves[env].items():
            x, color, style = curve["x"], colors[agent], STYLES[curve["baseline"]]
            if args.show_seeds and curve["n"] > 1:
                for y in curve["per_seed"]:
                    ax.plot(x, y, color=color, lw=1, ls=style["line"]["ls"], alpha=0.5 * style["line"]["alpha"])
            if curve["low"] is not None:
                ax.fill_between(x, curve["low"], curve["high"], color=color, alpha=style["band"], lw=0)
            ax.plot(x, curve["y"], color=color, **style["line"], marker="o" if len(x) == 1 else None, label=agent)
        ax.set_title(args.title or env)
        ax.set_xlabel(x_label)
        ax.set_ylabel(y_label)
        for side in ("top", "right"):
            ax.spines[side].set_visible(False)
        ax.tick_params(length=0)
        ax.grid(alpha=0.3, lw=0.6)
        if max(abs(curve["x"]).max() for curve in curves[env].values()) >= 1e3:
            ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
        ax.yaxis.set_major_formatter(StrMethodFormatter("{x:,g}"))
        if args.y_min is not None or args.y_max is not None:
            ax.set_ylim(args.y_min, args.y_max)

    # The legend and the notes go in a band below the grid, sized from their real extent.
    handles = [Line2D([], [], color=colors[a], marker="o", markersize=args.legend_marker_size,
                      **STYLES[baseline[a]]["line"]) for a in agents]
    options = {"frameon": False, "fontsize": args.legend_font_size or args.font_size, "handletextpad": 0.3,
               "handlelength": 2.5}
    ncol = args.legend_columns or _legend_columns(fig, handles, agents, options)
    legend = fig.legend(handles, agents, ncol=ncol, loc="lower center", **options)
    note_size = 0.75 * args.font_size
    wrapped = "\n".join(textwrap.fill(note, int(width * 72 / (0.5 * note_size))) for note in notes)
    text = fig.text(0.5, 0.0, wrapped, ha="center", va="bottom", fontsize=note_size, style="italic")
    legend_height = legend.get_window_extent().height / fig.dpi
    note_height = text.get_window_extent().height / fig.dpi + 0.1 if notes else 0.0
    height = rows * 5 + legend_height + note_height + 0.2
    fig.set_size_inches(width, height)
    text.set_position((0.5, 0.05 / height))
    legend.set_bbox_to_anchor((0.5, (note_height + 0.05) / height), transform=fig.transFigure)
    fig.tight_layout(rect=(0, (legend_height + note_height + 0.2) / height, 1, 1))


def _boolean(text):
    # Tonic took any non-empty string as True; here "false", "0", "no" mean False.
    return text.lower() not in ("false", "0", "no", "off", "")


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise PlotError(message)


def parse_args(argv=None):
    parser = _Parser(prog="python -m tonic_trl.plot", description=__doc__.split("\n")[0])
    add = parser.add_argument
    add("--paths", "--path", nargs="+", default=[], help="folders searched for log.csv (default: .)")
    add("--x_axis", default="train/steps")
    add("--y_axis", default="test/episode_score")
    add("--x_label")
    add("--y_label")
    add("--interval", default="bounds", choices=["bounds", "std", "ci", "none"])
    add("--statistic", default="mean", choices=list(STATISTICS))
    add("--window", type=int, default=1, help="moving-average window")
    add("--show_seeds", type=_boolean, nargs="?", const=True, default=False)
    add("--columns", type=int)
    add("--min_final_x", type=float, help="skip runs whose final x is below this (runs not that far yet)")
    add("--x_min", type=float, help=argparse.SUPPRESS)  # Tonic's name of --min_final_x: a deprecation line
    add("--x_max", type=float, help="cut curves after this x")
    add("--y_min", type=float)
    add("--y_max", type=float)
    add("--baselines", nargs="+", help="'all': next to runs, the baselines of the agents plotted (without "
        "--paths, every one); or agent names from --baselines_source, e.g. --baselines DDPG TD3")
    add("--baselines_source", default=str(DEFAULT_BASELINES), help="folder of env/agent/seed/log.csv")
    add("--name", help="output file stem (default: the env name, or 'results')")
    add("--save_formats", nargs="*", default=["pdf", "png"])
    add("--seconds", type=float, default=0, help=">0: re-read and re-plot every N seconds")
    add("--cmap")
    add("--legend_columns", type=int)
    add("--font_size", type=float, default=12)
    add("--font_family", default="serif")
    add("--legend_font_size", type=float)
    add("--legend_marker_size", type=float, default=10)
    add("--backend")
    add("--dpi", type=int, default=150)
    add("--title")
    add("--summary", nargs="?", const="", metavar="CSV", help="print a markdown table and write CSV "
        "(default <name>_summary.csv)")
    args = parser.parse_args(argv)
    if args.x_min is not None:
        report("Warning", "--x_min is deprecated: it is --min_final_x (it skips runs whose final x is below it)")
        if args.min_final_x is None:
            args.min_final_x = args.x_min
    if args.window < 1 or (args.columns is not None and args.columns < 1) or args.seconds < 0:
        raise PlotError("--window and --columns must be at least 1, --seconds at least 0")
    return args


def plot(args):
    interactive = choose_backend(args.backend)
    import matplotlib.pyplot as plt
    plt.rcParams.update({"font.size": args.font_size, "font.family": args.font_family})
    fig = plt.figure()
    while True:
        paths = args.paths or ([] if args.baselines else ["."])
        runs = load_runs(paths, args.x_axis, args.y_axis) if paths else []
        if args.baselines:
            baselines = load_baselines(args.baselines, args.baselines_source, args.x_axis, args.y_axis)
            if args.baselines == ["all"] and runs:
                baselines = plotted_agents_baselines(runs, baselines, args.baselines_source)
            runs = merge_baselines(runs, baselines)
        runs = prepare(runs, args.window, args.min_final_x, args.x_max)
        if not runs:
            raise PlotError("no runs left to plot after --min_final_x/--x_max")
        curves, notes = build(runs, args.statistic, args.interval)
        name = args.name or (next(iter(curves)) if len(curves) == 1 else "results")
        if args.save_formats or interactive:
            draw(fig, curves, notes, args)
        for extension in args.save_formats:
            fig.savefig(f"{name}.{extension}", dpi=args.dpi)
            report("Saved", f"{name}.{extension}")
        if args.summary is not None:
            rows = summarize(curves)
            print(summary_markdown(rows, args.x_axis), flush=True)
            write_summary_csv(rows, args.summary or f"{name}_summary.csv")
            report("Saved", args.summary or f"{name}_summary.csv")
        if args.seconds <= 0:
            if interactive:
                plt.show()
            return 0
        if interactive:
            plt.pause(args.seconds)
            if not plt.fignum_exists(fig.number):
                return 0
        else:
            time.sleep(args.seconds)


def main(argv=None):
    try:
        return plot(parse_args(argv))
    except KeyboardInterrupt:
        return 0  # the way to stop a live (--seconds) plot
    except (PlotError, OSError, ValueError, ImportError) as error:
        message = " ".join(str(error).split()) or type(error).__name__
        print(f"Error: {message}", file=sys.stderr, flush=True)
        return 2


if __name__ == "__main__":
    sys.exit(main())
