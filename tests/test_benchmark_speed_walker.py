"""speed_walker's --slices rounds: both runs stop at their window, then take turns, one at a
time, and each is timed by its own CPU time."""

import sys

import pytest

from benchmark.peers import speed_walker

# A stand-in for a library's train script: rows at 1000, ..., 7000 steps (DDPG's sliced
# schedule), `work` 5 ms chunks of CPU per 1000 steps; it stops itself after the row at 3000
# (the window's first) and from then on writes a line per chunk to its trace file.
FAKE_RUN = """
import csv, os, signal, sys, time
library, name, trace, work = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
folder = os.path.join("walker-walk", name, "0")
os.makedirs(folder, exist_ok=True)
stopped = False
with open(os.path.join(folder, "log.csv"), "w", newline="") as log, open(trace, "w") as trace_file:
    writer = csv.writer(log)
    writer.writerow(["train/steps", "train/seconds", "train/cpu_seconds"])
    for row in range(1, 8):
        for _ in range(work):
            end = time.process_time() + 0.005
            while time.process_time() < end:
                pass
            if stopped:
                trace_file.write(f"{time.monotonic()}\\n")
                trace_file.flush()
        writer.writerow([row * 1000, time.monotonic(), time.process_time()])
        log.flush()
        if row == 3:
            os.kill(os.getpid(), signal.SIGSTOP)
            stopped = True
"""


@pytest.fixture
def fake_runs(tmp_path, monkeypatch):
    def commands(library, agent, source, sliced=False):
        assert sliced
        name = f"Tonic-{agent}" if library == "tonic" else agent
        work = 20 if library == "tonic" else 10  # ours does half the work per step
        return [sys.executable, "-c", FAKE_RUN, library, name, str(tmp_path / f"{library}.trace"), str(work)]
    monkeypatch.setattr(speed_walker, "commands", commands)
    return tmp_path


def test_sliced_runs_take_turns_and_are_timed_by_cpu(fake_runs):
    tonic, ours = speed_walker.run_sliced("DDPG", "unused", str(fake_runs / "work"), 0.05, tonic_first=True)
    assert 1.6 < ours / tonic < 2.5  # half the CPU work per step; the other's turns do not count
    turns = sorted([(float(line), library) for library in ("tonic", "ours")
                    for line in (fake_runs / f"{library}.trace").read_text().split()])
    switches = sum(1 for (_, a), (_, b) in zip(turns, turns[1:]) if a != b)
    # Turns happened, and never side by side: each 0.05 s turn is one run's chunks alone.
    span = turns[-1][0] - turns[0][0]
    assert 4 <= switches <= span / 0.05 + 2


def test_a_run_that_fails_before_its_window_is_reported(tmp_path, monkeypatch):
    monkeypatch.setattr(speed_walker, "commands",
                        lambda library, agent, source, sliced=False: [sys.executable, "-c", "raise SystemExit(3)"])
    with pytest.raises(RuntimeError, match="tonic DDPG failed"):
        speed_walker.run_sliced("DDPG", "unused", str(tmp_path), 0.05, tonic_first=True)


def test_sliced_rounds_are_summarized(monkeypatch, capsys, tmp_path):
    speeds = iter([(100.0, 120.0), (100.0, 130.0), (100.0, 150.0)])
    monkeypatch.setattr(speed_walker, "run_sliced", lambda *args, **kwargs: next(speeds))
    speed_walker.main(["unused", "--agents", "DDPG", "--rounds", "3", "--slices", "1", "--work", str(tmp_path)])
    assert "| DDPG | 1.200, 1.300, 1.500 | 1.300 |" in capsys.readouterr().out


@pytest.mark.parametrize("stop_after", [None, 3])
def test_the_cpu_clocks_log_cpu_time_at_each_row(stop_after):
    # Our trainer's hook: each epoch row gets the CPU time (before the stop's row: no stop).
    hooks = []
    trainer = type("Trainer", (), {"register_hook": lambda self, point, hook: hooks.append((point, hook))})()
    exec(speed_walker.cpu_clock("ours", stop_after), {"trainer": trainer})
    (point, hook), = hooks
    assert point == "epoch_end"
    rows = [hook(trainer) for _ in range(2)]
    assert [set(row) for row in rows] == [{"train/cpu_seconds"}] * 2 and rows[0]["train/cpu_seconds"] > 0
    # Tonic's logger: the CPU time is stored before each row is dumped.
    stored, dumped = [], []
    logger = type("Logger", (), {"store": lambda self, key, value: stored.append(key),
                                 "dump": lambda self: dumped.append(list(stored))})()
    tonic = type("Tonic", (), {"logger": type("Module", (), {"get_current_logger": staticmethod(lambda: logger)})})
    exec(speed_walker.cpu_clock("tonic", stop_after), {"tonic": tonic})
    logger.dump()
    logger.dump()
    assert dumped == [["train/cpu_seconds"], ["train/cpu_seconds", "train/cpu_seconds"]]
