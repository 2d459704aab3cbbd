"""Plots training curves: `python -m tonic_trl.plot --paths RUNS ...`.

Run folders follow `env/agent/seed/log.csv`: one subplot per environment, each agent
aggregated across its seeds, with a shared legend below. As in Tonic, plus: seeds
logged at different x are aligned by interpolation (and the plot says so), bootstrap
confidence intervals (`--interval ci`), the interquartile mean (`--statistic iqm`) and
a `--summary` table.

example:
  python -m tonic_trl.plot --paths Pendulum-v1 --baselines all --interval ci --summary

The curves come from `tonic_trl.curves` (plain numpy: load_runs, prepare, align, aggregate,
iqm, bootstrap_ci, summarize); matplotlib is only imported to draw.
"""

import math
import os
import sys
import textwrap
import time
from pathlib import Path

from tonic_trl.cli import Parser, UserError, report

DEFAULT_BASELINES = Path(__file__).resolve().parent.parent / "benchmark" / "data"
NON_INTERACTIVE = {"agg", "cairo", "pdf", "pgf", "ps", "svg", "template"}
PlotError = UserError  # (plot's name for bad input, which the three scripts share)


def __getattr__(name):
    # The curves' functions (load_runs, align, aggregate...) are plot's too; numpy loads with
    # them at their first use, not for --help.
    import tonic_trl.curves as curves
    if name in curves.__all__:
        return getattr(curves, name)
    raise AttributeError(f"module 'tonic_trl.plot' has no attribute {name!r}")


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
        raise UserError(f"unknown colormap {name!r}") from None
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


class _Parser(Parser):
    def error(self, message):  # a UserError, as parse_args' other refusals, which main() prints
        raise UserError(self.problem(message))


def parser():
    parser = _Parser("python -m tonic_trl.plot", "\n\n".join(__doc__.split("\n\n")[:3]))  # not the internals
    add = parser.add_argument
    add("--paths", "--path", nargs="+", default=[], help="folders searched for log.csv files, or log.csv "
        "files (default: the current folder), e.g. --paths Pendulum-v1 HalfCheetah-v5/TD3")
    add("--x_axis", default="train/steps", help="the log column on x (default train/steps), "
        "e.g. --x_axis train/seconds")
    add("--y_axis", default="test/episode_score", help="the log column on y, or a statistic's name without "
        "/mean (default test/episode_score), e.g. --y_axis train/episode_score")
    add("--x_label", help="the x axis' label (default: Steps for train/steps, else the column), "
        "e.g. --x_label \"Env steps\"")
    add("--y_label", help="the y axis' label (default: Score for test/episode_score, else the column), "
        "e.g. --y_label Return")
    add("--interval", default="bounds", choices=["bounds", "std", "ci", "none"], help="the band around each "
        "curve: min/max across seeds (bounds, the default), the pooled std, a bootstrap 95%% CI, or none, "
        "e.g. --interval ci")
    add("--statistic", default="mean", choices=["mean", "iqm"], help="the curve across seeds: their mean "
        "(default) or interquartile mean, e.g. --statistic iqm")
    add("--window", type=int, default=1, help="moving-average window, in log rows (default 1: none), "
        "e.g. --window 5")
    add("--show_seeds", type=_boolean, nargs="?", const=True, default=False, help="also draw each seed's "
        "curve, thin (true/false; the flag alone: true), e.g. --show_seeds")
    add("--columns", type=int, help="subplots per row (default: about the square root of the envs), "
        "e.g. --columns 3")
    add("--min_final_x", type=float, help="skip runs whose final x is below this (runs not that far yet), "
        "e.g. --min_final_x 1e5")
    add("--x_min", type=float, help="deprecated, Tonic's name of --min_final_x (which it sets, with a "
        "warning), e.g. --x_min 1e5")
    add("--x_max", type=float, help="cut curves after this x, e.g. --x_max 5e5")
    add("--y_min", type=float, help="the y axis' lower limit (default: the data's), e.g. --y_min -1500")
    add("--y_max", type=float, help="the y axis' upper limit (default: the data's), e.g. --y_max 0")
    add("--baselines", nargs="+", help="'all': next to runs, the baselines of the agents plotted (without "
        "--paths, every one); or agent names from --baselines_source, e.g. --baselines DDPG TD3")
    add("--baselines_source", default=str(DEFAULT_BASELINES), help="folder of env/agent/seed/log.csv "
        "(default: benchmark/data, the shipped runs), e.g. --baselines_source ~/tonic/baselines")
    add("--name", help="output file stem (default: the env name, or 'results'), e.g. --name pendulum-td3")
    add("--save_formats", nargs="*", default=["pdf", "png"], help="file formats to save (default pdf png; "
        "none given: save nothing), e.g. --save_formats svg")
    add("--seconds", type=float, default=0, help=">0: re-read and re-plot every N seconds, to follow runs "
        "in progress (default 0: once), e.g. --seconds 60")
    add("--cmap", help="a matplotlib colormap for the agents (default tab10, hsv past 10 agents), "
        "e.g. --cmap Set1")
    add("--legend_columns", type=int, help="the legend's columns (default: as many as fit), "
        "e.g. --legend_columns 2")
    add("--font_size", type=float, default=12, help="text size in points (default 12), e.g. --font_size 14")
    add("--font_family", default="serif", help="matplotlib font family (default serif), "
        "e.g. --font_family sans-serif")
    add("--legend_font_size", type=float, help="the legend's text size (default: --font_size), "
        "e.g. --legend_font_size 10")
    add("--legend_marker_size", type=float, default=10, help="the legend's marker size (default 10), "
        "e.g. --legend_marker_size 6")
    add("--backend", help="matplotlib backend (default: matplotlib's, Agg without a display), "
        "e.g. --backend TkAgg")
    add("--dpi", type=int, default=150, help="resolution of the saved bitmaps (default 150), e.g. --dpi 300")
    add("--title", help="every subplot's title (default: its env), e.g. --title \"Pendulum, 5 seeds\"")
    add("--summary", nargs="?", const="", metavar="CSV", help="print a markdown table of the final scores "
        "and write it as CSV (default <name>_summary.csv), e.g. --summary results.csv")
    return parser


def parse_args(argv=None):
    args = parser().parse_args(argv)
    if args.x_min is not None:
        report("Warning", "--x_min is deprecated: it is --min_final_x (it skips runs whose final x is below it)")
        if args.min_final_x is None:
            args.min_final_x = args.x_min
    if args.window < 1 or (args.columns is not None and args.columns < 1) or args.seconds < 0:
        raise UserError("--window and --columns must be at least 1, --seconds at least 0")
    return args


def plot(args):
    from tonic_trl.curves import (build, load_baselines, load_runs, merge_baselines, plotted_agents_baselines,
                                  prepare, summarize, summary_markdown, write_summary_csv)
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
            raise UserError("no runs left to plot after --min_final_x/--x_max")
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
    except (UserError, OSError, ValueError, ImportError) as error:
        report("Error", error)
        return 2


if __name__ == "__main__":
    sys.exit(main())
