"""The three scripts' command lines: `--help` and a bad argument answer before torch loads, every
flag's help has an example, and the flags, defaults and aliases users rely on still parse."""

import argparse
import ast
import inspect
import json
import os
import subprocess
import sys
import time

import pytest

from tonic_trl import curves, play, plot, train

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPTS = {"train": train, "play": play, "plot": plot}
HEAVY = ("torch", "torchrl", "tensordict", "matplotlib")

# Runs tonic_trl.<script>.main(argv) and prints, as JSON on stdout's last line, its exit code and
# which heavy libraries were imported by then.
PROBE = """
import json, sys
from tonic_trl import {script} as script
try:
    code = script.main({argv!r})
except SystemExit as exit_:
    code = exit_.code
print(json.dumps({{"code": code, "loaded": sorted(m for m in {heavy!r} if m in sys.modules)}}))
"""


def probe(script, argv):
    """(exit code, heavy libraries loaded, stdout before the probe's line, stderr) of main(argv)
    in a fresh interpreter."""
    result = subprocess.run([sys.executable, "-c", PROBE.format(script=script, argv=argv, heavy=HEAVY)],
                            capture_output=True, text=True, timeout=120, cwd=ROOT)
    *out, last = result.stdout.rstrip("\n").split("\n")
    report = json.loads(last)
    return report["code"], report["loaded"], "\n".join(out), result.stderr


def parsers():
    return {name: module.parser() for name, module in SCRIPTS.items()}


@pytest.mark.parametrize("script", SCRIPTS)
def test_help_answers_before_torch_loads(script):
    code, loaded, out, err = probe(script, ["--help"])
    assert code == 0, err
    assert loaded == [], f"{script} --help imported {loaded}"
    assert f"python -m tonic_trl.{script}" in out and "e.g." in out and "example:" in out


@pytest.mark.parametrize("script, argv, fragment", [
    ("train", ["--parallel", "x"], "argument --parallel: invalid int value: 'x'"),
    ("train", ["--no_such_flag"], "unrecognized arguments: --no_such_flag"),
    ("train", ["--environment", "tonic_trl.envs.Gym('Pendulum-v1')"], "no agent: pass --agent"),
    ("train", ["--agent", "A()", "--environment", "E()", "--parallel", "0"], "must be at least 1"),
    ("train", ["--agent", "A()", "--environment", "E()", "--threads", "many"], "--threads 'many'"),
    ("train", ["--agent", "A()", "--environment", "E()", "--wandb_group", "g"], "add --wandb"),
    ("train", ["--restart", "--checkpoint", "5"], "drop --checkpoint 5"),
    ("play", ["--seed", "x"], "argument --seed: invalid int value: 'x'"),
    ("play", ["--path", "run", "--episodes", "0"], "--episodes must be at least 1"),
    ("play", ["--path", "run", "--video", "out.avi"], "must end in .mp4 or .gif"),
    ("play", ["--episodes", "1"], "pass --path RUN_FOLDER"),
    ("plot", ["--dpi", "x"], "argument --dpi: invalid int value: 'x'"),
    ("plot", ["--window", "0"], "--window and --columns must be at least 1"),
])
def test_a_bad_argument_is_one_error_line_before_torch_loads(script, argv, fragment):
    code, loaded, out, err = probe(script, argv)
    assert code == 2, err
    lines = err.rstrip("\n").split("\n")
    assert len(lines) == 1 and lines[0].startswith("Error: "), err
    assert fragment in lines[0], lines[0]
    assert loaded == [], f"{script} {argv} imported {loaded} before refusing it"


def test_an_argparse_error_names_the_help():
    code, _, _, err = probe("train", ["--seed", "x"])
    assert code == 2 and err.strip().endswith("(see python -m tonic_trl.train --help)"), err


def best_time(command, tries=3):
    """The shortest wall time of `tries` runs of `command`, after a warm-up run (which fills the
    file cache), so that another process's burst does not decide it."""
    subprocess.run(command, capture_output=True, timeout=120, cwd=ROOT, check=True)
    times = []
    for _ in range(tries):
        start = time.perf_counter()
        subprocess.run(command, capture_output=True, timeout=120, cwd=ROOT, check=True)
        times.append(time.perf_counter() - start)
    return min(times)


@pytest.mark.parametrize("script", SCRIPTS)
def test_help_is_fast(script):
    """Under 1 s beyond the interpreter's own start (which a loaded host slows down most): importing
    torch alone takes longer."""
    interpreter = best_time([sys.executable, "-c", "pass"])
    seconds = best_time([sys.executable, "-m", f"tonic_trl.{script}", "--help"])
    assert seconds - interpreter < 1.0, (f"{script} --help took {seconds:.2f} s, {interpreter:.2f} s of it the "
                                         f"interpreter's start (load average {os.getloadavg()[0]:.1f})")


@pytest.mark.parametrize("script", SCRIPTS)
def test_every_flag_has_help_with_an_example(script):
    parser = parsers()[script]
    flags = [action for action in parser._actions if not isinstance(action, argparse._HelpAction)]
    assert flags
    for action in flags:
        name = action.option_strings[0]
        assert action.help and action.help != argparse.SUPPRESS, f"{script} {name} has no help"
        assert "e.g. " in action.help, f"{script} {name}'s help gives no example: {action.help!r}"
        example = action.help.rsplit("e.g. ", 1)[1]
        assert any(option in example for option in action.option_strings), \
            f"{script} {name}'s example does not use the flag: {example!r}"
        parser.format_help()  # a help string with a stray % fails here


def test_train_flags_defaults_and_aliases():
    parse = train.parser().parse_args
    args = parse([])
    assert (args.parallel, args.sequential, args.seed, args.checkpoint, args.restart, args.verbose,
            args.inexact_resume, args.wandb) == (1, 1, 0, "last", False, False, False, None)
    args = parse(["--env", "E()", "--test_env", "T()", "--inexact_resume", "--wandb"])
    assert (args.environment, args.test_environment, args.inexact_resume, args.wandb) == ("E()", "T()", True, True)
    assert parse(["--inexact-resume", "--wandb", "offline"]).inexact_resume


def test_train_settle_fills_the_defaults_before_torch_loads():
    """settle() (what main() calls first) completes the flags from train()'s defaults."""
    defaults = {key: parameter.default for key, parameter in inspect.signature(train.train).parameters.items()}
    settings = train.settle({**defaults, "agent": "A()", "environment": "E()"})
    assert (settings.test_environment, settings.trainer, settings.recorded["checkpoint"], settings.threads) == \
        ("E()", "tonic_trl.Trainer()", "last", None)
    assert settings.resume_path is None and settings.wandb_mode is None and not settings.candidates


def test_play_flags_defaults_and_aliases():
    args = play.parser().parse_args(["--env", "E()"])
    assert (args.environment, args.checkpoint, args.seed, args.device, args.episodes, args.video) == \
        ("E()", "last", 0, "cpu", None, None)


def test_plot_flags_defaults_and_aliases(capsys):
    args = plot.parse_args(["--path", "runs", "--x_min", "5"])
    assert args.paths == ["runs"] and args.min_final_x == 5
    assert "--x_min is deprecated" in capsys.readouterr().err
    statistics = next(action for action in plot.parser()._actions if action.dest == "statistic").choices
    assert list(statistics) == list(curves.STATISTICS)  # the parser names them without loading numpy
    args = plot.parse_args([])
    assert (args.x_axis, args.y_axis, args.interval, args.statistic, args.window, args.save_formats,
            args.dpi) == ("train/steps", "test/episode_score", "bounds", "mean", 1, ["pdf", "png"], 150)


def test_no_script_imports_another_scripts_private_names():
    """Shared pieces live in tonic_trl/cli.py: no module imports a `_name` of train, play or plot
    from outside that script."""
    package = os.path.join(ROOT, "tonic_trl")
    found = []
    for folder, _, files in os.walk(package):
        for file in (name for name in files if name.endswith(".py")):
            path = os.path.join(folder, file)
            module = os.path.relpath(path, ROOT)[:-3].replace(os.sep, ".").removesuffix(".__init__")
            for node in ast.walk(ast.parse(open(path).read())):
                if not isinstance(node, ast.ImportFrom) or not node.module:
                    continue
                script = next((s for s in ("tonic_trl.train", "tonic_trl.play", "tonic_trl.plot")
                               if node.module == s or node.module.startswith(s + ".")), None)
                if script and not (module == script or module.startswith(script + ".")):
                    found += [f"{module} imports {node.module}.{alias.name}" for alias in node.names
                              if alias.name.startswith("_")]
    assert not found, found


def test_play_is_a_package_of_small_modules():
    folder = os.path.join(ROOT, "tonic_trl", "play")
    sizes = {name: sum(1 for _ in open(os.path.join(folder, name))) for name in os.listdir(folder)
             if name.endswith(".py")}
    assert {"__main__.py", "runs.py", "loading.py", "rendering.py", "video.py", "viewer.py"} <= set(sizes)
    assert max(sizes.values()) <= 400, sizes
