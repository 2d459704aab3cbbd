import csv
import os
import subprocess
import sys

import numpy as np
import pytest

from tonic_trl import plot

ENVS, AGENTS, SEEDS = ["EnvA-v1", "EnvB-v1"], ["AgentA", "AgentB"], ["0", "1", "2"]
BASE = {("EnvA-v1", "AgentA"): 10.0, ("EnvA-v1", "AgentB"): 20.0,
        ("EnvB-v1", "AgentA"): -100.0, ("EnvB-v1", "AgentB"): 1000.0}
OFFSET = {"0": 0.0, "1": 3.0, "2": 6.0}  # across-seed mean 3, population variance 6
STEPS = [1000.0, 2000.0, 3000.0, 4000.0, 5000.0]
SHIFTED = ("EnvA-v1", "AgentA", "2")  # logged at 1500, 2500, ... 5500


def score(env, agent, seed, step):
    return BASE[env, agent] + OFFSET[seed] + step / 1000  # linear, so interpolation is exact


def write_log(folder, steps, means, stds=None, extra=None):
    os.makedirs(folder, exist_ok=True)
    columns = {"test/episode_score/mean": means, "train/steps": steps,
               "test/episode_score/std": stds if stds is not None else [1.0] * len(steps),
               "test/episode_score/min": means, "test/episode_score/max": means,
               "test/episode_score/size": [5.0] * len(steps), "train/episodes": [""] + [1.0] * (len(steps) - 1)}
    columns.update(extra or {})
    keys = sorted(columns)
    with open(os.path.join(folder, "log.csv"), "w", newline="") as file:
        writer = csv.writer(file, lineterminator="\n")
        writer.writerow(keys)
        for i in range(len(steps)):
            writer.writerow(["" if columns[key][i] is None else columns[key][i] for key in keys])


@pytest.fixture
def logs(tmp_path):
    root = tmp_path / "runs"
    for env in ENVS:
        for agent in AGENTS:
            for seed in SEEDS:
                steps = [s + 500 for s in STEPS] if (env, agent, seed) == SHIFTED else STEPS
                write_log(root / env / agent / seed, steps, [score(env, agent, seed, s) for s in steps],
                          stds=[int(seed) + 1.0] * len(steps))
    return root


def group(runs, env, agent):
    return [run for run in runs if run.env == env and run.agent == agent]


def test_load_runs_folder_convention(logs):
    runs = plot.load_runs([str(logs)])
    assert len(runs) == 12
    assert sorted({(r.env, r.agent) for r in runs}) == sorted(BASE)
    run = next(r for r in runs if (r.env, r.agent, r.seed) == ("EnvB-v1", "AgentB", "1"))
    np.testing.assert_array_equal(run.x, STEPS)
    np.testing.assert_allclose(run.y, [1003 + s / 1000 for s in STEPS])  # resolved test/episode_score/mean
    np.testing.assert_allclose(run.std, 2.0)  # and its /std


def test_empty_cells_and_y_axis_forms(tmp_path):
    # Missing values (empty cells, Tonic's literal None) drop the row, as before any episode ended.
    write_log(tmp_path / "E-v0" / "A" / "0", STEPS, ["", "None", 3.0, 4.0, 5.0])
    (run,) = plot.load_runs([str(tmp_path)])
    np.testing.assert_array_equal(run.x, STEPS[2:])
    np.testing.assert_array_equal(run.y, [3.0, 4.0, 5.0])
    (run,) = plot.load_runs([str(tmp_path)], y_axis="test/episode_score/mean")
    assert run.std is not None  # an explicit /mean still finds its /std
    (run,) = plot.load_runs([str(tmp_path / "E-v0" / "A" / "0" / "log.csv")], y_axis="train/episodes")
    assert run.std is None and len(run.x) == 4


def test_aggregate_mean_bounds_and_pooled_std(logs):
    runs = plot.load_runs([str(logs)])
    aligned = plot.align(group(runs, "EnvB-v1", "AgentB"))
    assert not aligned["interpolated"]
    np.testing.assert_array_equal(aligned["x"], STEPS)
    curve = plot.aggregate(aligned, interval="bounds")
    trend = np.array(STEPS) / 1000
    np.testing.assert_allclose(curve["mean"], 1003 + trend)
    np.testing.assert_allclose(curve["y"], curve["mean"])
    np.testing.assert_allclose(curve["low"], 1000 + trend)
    np.testing.assert_allclose(curve["high"], 1006 + trend)
    # Tonic: sqrt(mean of within-seed variances + variance of seed means) = sqrt((1+4+9)/3 + 6)
    np.testing.assert_allclose(curve["std"], np.sqrt(14 / 3 + 6))
    band = plot.aggregate(aligned, interval="std")
    np.testing.assert_allclose(band["high"] - band["y"], np.sqrt(14 / 3 + 6))
    assert plot.aggregate(aligned, interval="none")["low"] is None


def test_pooled_std_without_std_column():
    curve = plot.aggregate({"x": [0, 1], "y": [[0.0, 2.0], [2.0, 6.0]]})
    np.testing.assert_allclose(curve["std"], [1.0, 2.0])  # only the spread of the seed means


def test_align_interpolates_shifted_seed(logs):
    runs = plot.load_runs([str(logs)])
    aligned = plot.align(group(runs, "EnvA-v1", "AgentA"))
    assert aligned["interpolated"]
    assert aligned["seeds"] == ["0", "1", "2"]
    # The range all seeds cover is [1500, 5000]; the grid is the majority's x inside it.
    np.testing.assert_array_equal(aligned["x"], [2000, 3000, 4000, 5000])
    expected = [[score("EnvA-v1", "AgentA", seed, s) for s in aligned["x"]] for seed in SEEDS]
    np.testing.assert_allclose(aligned["y"], expected)
    np.testing.assert_allclose(aligned["std"][2], 3.0)
    curve = plot.aggregate(aligned)
    np.testing.assert_allclose(curve["mean"], 13 + aligned["x"] / 1000)


def test_align_identical_steps_cuts_to_shortest():
    runs = [plot.Run("E", "A", "0", np.array([1.0, 2, 3]), np.array([1.0, 2, 3])),
            plot.Run("E", "A", "1", np.array([1.0, 2, 3, 4]), np.array([5.0, 6, 7, 8]))]
    aligned = plot.align(runs)
    assert not aligned["interpolated"] and aligned["std"] is None
    np.testing.assert_array_equal(aligned["x"], [1, 2, 3])
    np.testing.assert_array_equal(aligned["y"], [[1, 2, 3], [5, 6, 7]])
    disjoint = [runs[0], plot.Run("E", "A", "2", np.array([10.0, 11]), np.array([0.0, 0]))]
    with pytest.raises(plot.PlotError, match="share no x range"):
        plot.align(disjoint)


def test_iqm_hand_checked():
    # 8 values: cut 2 at each end of [1, 2, 3, 4, 5, 6, 7, 100] -> mean(3, 4, 5, 6) = 4.5
    assert plot.iqm([7, 1, 100, 3, 2, 6, 5, 4]) == pytest.approx(4.5)
    assert plot.iqm([1, 2, 30]) == pytest.approx(11.0)  # int(3 / 4) = 0 cut: the mean
    assert plot.iqm([1, 2, 3, 40]) == pytest.approx(2.5)
    columns = np.array([[1, 10], [2, 20], [3, 30], [400, -5]])
    np.testing.assert_allclose(plot.iqm(columns, axis=0), [2.5, 15.0])


def test_bootstrap_ci_contains_mean_shrinks_and_is_reproducible():
    rng = np.random.default_rng(123)
    few, many = rng.normal(5.0, 2.0, size=5), rng.normal(5.0, 2.0, size=80)
    for values in few, many:
        low, high = plot.bootstrap_ci(values)
        assert low < values.mean() < high
        low, high = plot.bootstrap_ci(values, "iqm")
        assert low < plot.iqm(values) < high
    width = {n: np.subtract(*plot.bootstrap_ci(v)[::-1]) for n, v in [(5, few), (80, many)]}
    assert 0 < width[80] < width[5] / 2
    assert plot.bootstrap_ci(few) == plot.bootstrap_ci(few)  # fixed RNG seed
    assert plot.bootstrap_ci([3.0, 3.0, 3.0]) == (3.0, 3.0)
    curves = np.stack([few, few + 10], axis=1)  # per-step intervals, whole seeds resampled
    low, high = plot.bootstrap_ci(curves)
    np.testing.assert_allclose(high - low, width[5] * np.ones(2))


def test_aggregate_iqm_with_ci():
    ys = np.array([[0.0, 0.0], [1.0, 10.0], [2.0, 20.0], [100.0, 30.0]])
    curve = plot.aggregate({"x": [0, 1], "y": ys}, statistic="iqm", interval="ci")
    np.testing.assert_allclose(curve["y"], [1.5, 15.0])
    assert np.all(curve["low"] <= curve["y"]) and np.all(curve["y"] <= curve["high"])
    assert np.all(curve["low"] >= ys.min(axis=0)) and np.all(curve["high"] <= ys.max(axis=0))


def test_smooth_and_prepare():
    np.testing.assert_allclose(plot.smooth([0.0, 3.0, 6.0], 3), [1.5, 3.0, 4.5])  # edge-corrected
    np.testing.assert_allclose(plot.smooth([1.0, 5.0, 9.0], 10), [3.0, 5.0, 7.0])  # window capped at 3
    run = plot.Run("E", "A", "0", np.array([1.0, 2, 3, 4]), np.array([0.0, 3, 6, 9]), np.ones(4))
    short = plot.Run("E", "A", "1", np.array([1.0, 2]), np.array([0.0, 0]))
    prepared = plot.prepare([run, short], window=3, x_min=3, x_max=3.5)
    assert len(prepared) == 1  # the run ending before x_min is skipped
    np.testing.assert_allclose(prepared[0].x, [1, 2, 3])
    np.testing.assert_allclose(prepared[0].y, [1.5, 3.0, 6.0])  # smoothed before the x_max cut


def test_summary_table_values(logs, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert plot.main(["--paths", str(logs), "--backend", "agg", "--save_formats", "--summary", "table.csv"]) == 0
    with open(tmp_path / "table.csv", newline="") as file:
        rows = {(row["env"], row["agent"]): row for row in csv.DictReader(file)}
    assert len(rows) == 4
    row = rows["EnvB-v1", "AgentB"]
    assert int(row["seeds"]) == 3 and float(row["x"]) == 5000
    finals = np.array([1005.0, 1008.0, 1011.0])
    assert float(row["mean"]) == pytest.approx(1008.0)
    assert float(row["iqm"]) == pytest.approx(1008.0)  # 3 seeds: nothing trimmed
    assert (float(row["ci_low"]), float(row["ci_high"])) == pytest.approx(plot.bootstrap_ci(finals))
    assert 1005.0 <= float(row["ci_low"]) < 1008.0 < float(row["ci_high"]) <= 1011.0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("| env | agent | seeds |") and len(out) == 6
    assert any(line.startswith("| EnvB-v1 | AgentB | 3 | 5,000 | 1,008.0 [") for line in out)
    assert not (tmp_path / "results.png").exists()  # `--save_formats` with nothing disables saving


def test_png_and_pdf_written(logs, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code = plot.main(["--paths", str(logs), "--backend", "agg", "--interval", "ci", "--statistic", "iqm",
                      "--show_seeds", "--window", "2", "--x_max", "4000"])
    assert code == 0
    assert (tmp_path / "results.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "results.pdf").read_bytes()[:5] == b"%PDF-"
    err = capsys.readouterr().err
    assert "EnvA-v1/AgentA: seeds were logged at different x" in err
    assert "EnvB-v1/AgentB" not in err
    # One env: the file is named after it.
    assert plot.main(["--path", str(logs / "EnvB-v1"), "--backend", "agg", "--save_formats", "png"]) == 0
    assert (tmp_path / "EnvB-v1.png").exists()


def test_baselines_clash_and_version_mix(logs, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    source = tmp_path / "bench"
    write_log(source / "EnvA-v0" / "AgentA" / "0", STEPS, [1.0] * 5)
    write_log(source / "EnvA-v0" / "Other" / "0", STEPS, [2.0] * 5)
    write_log(source / "Solo-v1" / "AgentA" / "0", STEPS, [3.0] * 5)
    own = plot.load_runs([str(logs)])
    merged = plot.merge_baselines(own, plot.load_baselines(["all"], str(source), "train/steps", "test/episode_score"))
    added = {(r.env, r.agent, r.origin) for r in merged[len(own):]}
    assert added == {("EnvA-v1", "AgentA (baseline)", "EnvA-v0"), ("EnvA-v1", "Other", "EnvA-v0")}
    args = ["--paths", str(logs), "--backend", "agg", "--save_formats", "png", "--baselines_source", str(source)]
    assert plot.main(args + ["--baselines", "Other"]) == 0
    assert "Warning: subplot EnvA-v1 mixes environment versions EnvA-v0, EnvA-v1" in capsys.readouterr().err
    # Without --paths, every baseline env is plotted.
    assert plot.main(["--baselines", "all", "--baselines_source", str(source), "--backend", "agg",
                      "--save_formats", "png", "--name", "bench"]) == 0
    assert (tmp_path / "bench.png").exists()


def error_line(capsys):
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()  # notes about the data may come first
    errors = [line for line in lines if line.startswith("Error: ")]
    assert len(errors) == 1 and lines[-1] == errors[0], captured.err
    assert "Traceback" not in captured.err + captured.out
    return errors[0]


def test_errors_are_one_line(logs, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "empty").mkdir()
    assert plot.main(["--paths", str(tmp_path / "empty"), "--backend", "agg"]) == 2
    assert f"no log.csv found under {tmp_path / 'empty'}" in error_line(capsys)

    assert plot.main(["--paths", str(tmp_path / "missing")]) == 2
    assert "path not found" in error_line(capsys)

    assert plot.main(["--paths", str(logs), "--y_axis", "test/return", "--backend", "agg"]) == 2
    line = error_line(capsys)
    assert "'test/return'" in line and "available: test/episode_score, train/episodes, train/steps" in line

    assert plot.main(["--paths", str(logs), "--x_axis", "train/seconds", "--backend", "agg"]) == 2
    assert "x column 'train/seconds'" in error_line(capsys)

    assert plot.main(["--baselines", "all", "--baselines_source", str(tmp_path / "nope"), "--backend", "agg"]) == 2
    assert f"baselines source not found: {tmp_path / 'nope'}" in error_line(capsys)

    assert plot.main(["--paths", str(logs), "--baselines", "Ghost", "--baselines_source", str(logs),
                      "--backend", "agg"]) == 2
    assert "baselines Ghost not in" in error_line(capsys)

    for bad in (["--interval", "wide"], ["--window", "0"], ["--no_such_flag"], ["--dpi", "x"]):
        assert plot.main(["--paths", str(logs)] + bad) == 2
        error_line(capsys)

    assert plot.main(["--paths", str(logs), "--backend", "agg", "--cmap", "nocolors"]) == 2
    assert "unknown colormap" in error_line(capsys)
    assert plot.main(["--paths", str(logs), "--backend", "agg", "--save_formats", "xyz"]) == 2
    error_line(capsys)


def test_default_baselines_source_points_into_the_repository():
    assert plot.DEFAULT_BASELINES == plot.Path(plot.__file__).resolve().parent.parent / "benchmark" / "data"


def test_headless_without_display_does_not_block(logs, tmp_path):
    env = {key: value for key, value in os.environ.items() if key not in ("DISPLAY", "WAYLAND_DISPLAY", "MPLBACKEND")}
    result = subprocess.run([sys.executable, "-m", "tonic_trl.plot", "--paths", str(logs), "--save_formats", "png"],
                            cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "results.png").exists()


def test_shipped_baseline_data_loads_with_at_least_three_seeds_per_reference_run():
    runs = plot.load_baselines(["all"], str(plot.DEFAULT_BASELINES), "train/steps", "test/episode_score")
    seeds = {}
    for run in runs:
        seeds.setdefault((run.env, run.agent), set()).add(run.seed)
    off_policy = ["DDPG", "TD3", "D4PG", "TD4", "SAC", "MPO", "NormalRandom", "UniformRandom",
                  "OrnsteinUhlenbeck", "Constant"]
    expected = ([("InvertedPendulum-v5", agent) for agent in ("A2C", "PPO", "TRPO")]
                + [("Pendulum-v1", agent) for agent in off_policy]
                + [("cartpole-swingup", agent) for agent in ("D4PG", "TD4", "MPO")])
    for key in expected:  # seeds 0-2 at least (the parity runs have 0-4)
        assert {"0", "1", "2"} <= seeds.get(key, set()), (key, seeds.get(key))


# ---------------------------------------------------------------- what a plot shows


def drawn_lines(capsys, arguments):
    """The curves plot.main(arguments) draws: {label: line}, with stderr."""
    import matplotlib.pyplot as plt
    plt.close("all")
    assert plot.main([*arguments, "--backend", "agg", "--save_formats", "png"]) == 0
    lines = {line.get_label(): line for ax in plt.gcf().axes for line in ax.get_lines()}
    return lines, capsys.readouterr().err


def test_a_run_plus_baselines_all_draws_what_the_readme_says(tmp_path, monkeypatch, capsys):
    """The README's TD3 run, then `plot --paths Pendulum-v1 --baselines all` with the shipped
    baselines: two curves, the run's and TD3's baseline, as the README says (not the 12
    agents recorded for Pendulum-v1); the run solid and strong, the baseline dashed and lighter."""
    monkeypatch.chdir(tmp_path)
    write_log(tmp_path / "Pendulum-v1" / "TD3" / "0", [2000.0 * k for k in range(1, 7)],
              [-1000.0 + 150 * k for k in range(6)])
    lines, _ = drawn_lines(capsys, ["--paths", "Pendulum-v1", "--baselines", "all"])
    assert sorted(lines) == ["TD3", "TD3 (baseline)"]
    readme = (plot.Path(plot.__file__).resolve().parent.parent / "README.md").read_text()
    assert "`TD3 (baseline)` next to a `TD3` run: two curves after the TD3 run above" in readme
    assert "--paths Pendulum-v1 --baselines all" in readme
    run, baseline = lines["TD3"], lines["TD3 (baseline)"]
    assert run.get_linestyle() == "-" and run.get_alpha() == 1 and run.get_linewidth() >= 2
    assert baseline.get_linestyle() == "--" and baseline.get_alpha() < 1
    assert run.get_color() != baseline.get_color()

    # Names pick agents, any of the recorded ones.
    lines, _ = drawn_lines(capsys, ["--paths", "Pendulum-v1", "--baselines", "DDPG", "D4PG"])
    assert sorted(lines) == ["D4PG", "DDPG", "TD3"]
    assert lines["DDPG"].get_linestyle() == lines["D4PG"].get_linestyle() == "--"


def test_baselines_all_for_an_agent_without_baselines_warns(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    write_log(tmp_path / "Pendulum-v1" / "Mine" / "0", STEPS, [1.0] * 5)
    lines, err = drawn_lines(capsys, ["--paths", "Pendulum-v1", "--baselines", "all"])
    assert list(lines) == ["Mine"]
    assert "Warning: no baselines of Mine in" in err and "name some with --baselines NAMES" in err


def test_a_seed_that_stopped_early_is_left_out_with_one_warning(logs, capsys):
    """A fourth seed of EnvB-v1/AgentB stopped after its first row (an interrupted run): it is
    left out, with one warning line, instead of cutting the curve to one point."""
    write_log(logs / "EnvB-v1" / "AgentB" / "3", STEPS[:1], [score("EnvB-v1", "AgentB", "0", STEPS[0])])
    curves, _ = plot.build(plot.load_runs([str(logs)]))
    curve = curves["EnvB-v1"]["AgentB"]
    assert curve["n"] == 3 and list(curve["x"]) == STEPS
    np.testing.assert_allclose(curve["y"], [1003 + s / 1000 for s in STEPS])  # seeds 0-2 only
    warnings = [line for line in capsys.readouterr().err.splitlines() if line.startswith("Warning")]
    assert warnings == ["Warning: EnvB-v1/AgentB: left out seed(s) 3, which stop at 1000, before the other "
                        "seeds (to 5000)"]
    # A seed logged at other x but as far (seed 2 of EnvA-v1/AgentA, shifted by 500) stays in.
    assert curves["EnvA-v1"]["AgentA"]["n"] == 3


def test_x_min_is_a_deprecated_name_of_min_final_x(logs, capsys):
    args = plot.parse_args(["--paths", str(logs), "--x_min", "3000"])
    assert args.min_final_x == 3000
    assert "--x_min is deprecated: it is --min_final_x" in capsys.readouterr().err
    assert plot.parse_args(["--min_final_x", "3000"]).min_final_x == 3000
    assert "deprecated" not in capsys.readouterr().err


@pytest.mark.parametrize("count", [4, 10, 12, 20])
def test_agent_colours_have_distinct_hues(count):
    """No look-alike pairs (tab20's colours come in pairs of one hue, light and dark)."""
    import colorsys
    colours = plot.agent_colors([f"agent{i}" for i in range(count)]).values()
    hues = [colorsys.rgb_to_hsv(*colour[:3]) for colour in colours]
    for i, (hue, saturation, _) in enumerate(hues):
        for other, other_saturation, _ in hues[i + 1:]:
            if saturation > 0.2 and other_saturation > 0.2:  # (tab10's grey has no hue)
                # tab10's closest pair (red, brown) is 10 degrees apart, tab20's pairs 0 to 9.
                assert min(abs(hue - other), 1 - abs(hue - other)) * 360 > 6
