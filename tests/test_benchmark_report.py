"""benchmark/report.py: the results pages are what their logs say."""

import os

import pytest

from benchmark import report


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
