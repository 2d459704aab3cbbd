"""benchmark/report.py: the results pages are what their logs say."""

import itertools
import os

import numpy as np
import pytest

from benchmark import logs, report, report_learning


@pytest.mark.parametrize("name", sorted(report.PAGES))
def test_committed_page_equals_the_page_built_from_the_logs(name):
    with open(os.path.join(report.RESULTS, f"{name}.md")) as file:
        committed = file.read()
    assert committed == report.PAGES[name](), f"run: python -m benchmark.report {name} --write"


def write_run(folder, rows, commit="abcdef0123"):
    os.makedirs(folder)
    with open(os.path.join(folder, "config.yaml"), "w") as file:
        file.write(f"commit: {commit}\n")
    with open(os.path.join(folder, "log.csv"), "w") as file:
        file.write("train/steps,test/episode_score/mean,train/seconds\n")
        file.writelines(f"{steps},{score},1.0\n" for steps, score in rows)


def test_interop_section_reads_first_reach_final_and_best(tmp_path, monkeypatch):
    monkeypatch.setattr(report, "DATA", str(tmp_path))
    runs = tmp_path / "Pendulum-v1" / "interop-SAC"
    write_run(str(runs / "0"), [(2000, -1400.0), (4000, -240.0), (6000, -260.0)])
    write_run(str(runs / "1"), [(2000, -1500.0), (4000, -900.0)])
    lines = report.interop_section("SAC", "Pendulum-v1", -250, 6000)
    assert "| 0 | 6,000 | 4,000 | -260.0 | -240.0 | abcdef0 |" in lines
    assert "| 1 | 4,000 (unfinished) | not reached | -900.0 | -900.0 | abcdef0 |" in lines
    assert "1 of 2 recorded seeds reach the target within the budget." in lines


# The statistics of the learning and parity pages, each against a value computed here by hand.

def exact_bootstrap_iqm(values):
    """Every resample of the values (with replacement) equally likely: the exact distribution of the IQM
    of the middle half, cut int(n / 4) at each end."""
    n, cut = len(values), len(values) // 4
    return np.array([np.mean(sorted(values[i] for i in draw)[cut:n - cut])
                     for draw in itertools.product(range(n), repeat=n)])


def quantile(distribution, probability):
    """The smallest value whose cumulative probability reaches `probability`."""
    return min(value for value in np.unique(distribution) if (distribution <= value).mean() >= probability)


def test_summary_gives_the_iqm_and_a_bootstrap_ci_inside_the_exact_quantiles():
    values = [0.0, 10.0, 20.0, 30.0, 40.0]
    stats = logs.summary(values)
    assert stats["iqm"] == pytest.approx((10 + 20 + 30) / 3)  # the 0 and the 40 cut
    assert stats["mean"] == pytest.approx(20.0)
    exact = exact_bootstrap_iqm(values)
    # 2,000 resamples put the 2.5% and 97.5% points within a percent of the exact ones.
    assert quantile(exact, 0.015) <= stats["iqm_ci"][0] <= quantile(exact, 0.035)
    assert quantile(exact, 0.965) <= stats["iqm_ci"][1] <= quantile(exact, 0.985)
    assert stats["iqm_ci"][0] > min(values) and stats["iqm_ci"][1] < max(values)


@pytest.mark.parametrize("ours, verdict", [
    ((101, (90, 110)), "met: IQM above Tonic's"),
    ((96, (90, 99)), "met: IQM within 5% of Tonic's"),
    ((90, (85, 95.5)), "met: the IQMs' CIs overlap"),
    ((90, (85, 94)), "missed"),
])
def test_parity_is_an_iqm_within_five_percent_or_overlapping_cis(ours, verdict):
    theirs = {"iqm": 100.0, "iqm_ci": (95.0, 105.0)}
    assert logs.parity({"iqm": ours[0], "iqm_ci": ours[1]}, theirs) == verdict


def test_pairs_ahead_and_the_exact_rank_sum_p():
    ours, theirs = [3, 4, 5], [1, 2, 6]
    assert logs.pairs_ahead(ours, theirs) == 3  # 6 beats each of ours
    # Mann-Whitney's U for 3 and 3 values takes 0, 1, ..., 9 in 1, 1, 2, 3, 3, 3, 3, 2, 1, 1 of the 20 splits.
    assert logs.rank_sum_p(ours, theirs) == pytest.approx((1 + 1 + 2 + 3) / 20)
    assert logs.rank_sum_p([4, 5, 6], [1, 2, 3]) == pytest.approx(1 / 20)


def test_failed_seeds_end_under_half_the_best():
    assert logs.failed([10.0, 4.0, 6.0, 5.0]) == [1]
    with pytest.raises(ValueError, match="positive best"):  # half of a negative best is no threshold
        logs.failed([-100.0, -300.0])


def write_columns(folder, columns, config="commit: abcdef0123\n"):
    os.makedirs(folder)
    if config:
        with open(os.path.join(folder, "config.yaml"), "w") as file:
            file.write(config)
    with open(os.path.join(folder, "log.csv"), "w") as file:
        file.write(",".join(columns) + "\n")
        file.writelines(",".join(str(value) for value in row) + "\n" for row in zip(*columns.values()))


def test_runs_read_firsts_finals_and_the_failed_seeds_actions(tmp_path, monkeypatch):
    monkeypatch.setattr(logs, "DATA", str(tmp_path))
    runs = tmp_path / "cartpole-swingup" / "D4PG"
    steps = [10000, 20000, 30000, 40000]
    write_columns(str(runs / "0"), {logs.STEPS: steps, logs.SCORE: [100, 720, 690, 800],
                                    "test/action/mean": [0.9, 1.0, 0.2, 0.1]}, config=None)
    write_columns(str(runs / "1"), {logs.STEPS: steps, logs.SCORE: [75, 74, 76, 75],
                                    "test/action/mean": [0.2, 0.5, 1.0, 0.98]}, config=None)
    read = report_learning.Runs("cartpole-swingup", "D4PG", target=700)
    assert read.firsts == [20000, None] and list(read.finals) == [800, 75] and read.reached == [0]
    assert report_learning.table([read])[-1] == (
        "| cartpole-swingup | D4PG | 2 | 40,000 | 700 | 20,000, - | 800, 75.0 | 438 ± 362 | 800, 76.0 |")
    # Seed 1 fails; its evaluations after the 20,000-step warm-up are the ones at 30k and 40k.
    assert report_learning.failures(read) == [(1, [76.0, 75.0], [1.0, 0.98])]
    assert report_learning.Runs("cartpole-swingup", "D4PG", until=20000).steps == [20000]


def test_wrap_fills_prose_and_keeps_tables_code_and_headings():
    long = "word " * 30
    lines = report_learning.wrap(["# " + long, "| " + long + "|", "    " + long, "- " + long, long], width=40)
    assert lines[:3] == ["# " + long, "| " + long + "|", "    " + long]
    assert all(len(line) <= 40 for line in lines[3:]) and lines[4].startswith("  word")


def test_curves_give_each_evaluation_per_seed_and_the_mean_where_every_seed_has_one(tmp_path, monkeypatch):
    monkeypatch.setattr(logs, "DATA", str(tmp_path))
    runs = tmp_path / "Pendulum-v1" / "SAC"
    write_columns(str(runs / "0"), {logs.STEPS: [2000, 4000], logs.SCORE: [-1500, -200]})
    write_columns(str(runs / "1"), {logs.STEPS: [2000], logs.SCORE: [-1300]})
    lines = report_learning.curves([report_learning.Runs("Pendulum-v1", "SAC")])
    assert lines[-2:] == ["| 2,000 | -1,500 | -1,300 | -1,400 |", "| 4,000 | -200 |  |  |"]


def test_a_finding_the_logs_no_longer_support_stops_the_page():
    assert report_learning.claim(True, "the finding") == "the finding"
    with pytest.raises(ValueError, match="no longer support this finding, rewrite it: the finding"):
        report_learning.claim(False, "the finding")
