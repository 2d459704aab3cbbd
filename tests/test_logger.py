import csv
import os
import sys
import warnings

import numpy as np
import pytest
import torch
import yaml

from tonic_trl.logger import Logger, format_table


def read_csv(path):
    with open(os.path.join(path, "log.csv"), newline="") as file:
        rows = list(csv.reader(file))
    return rows[0], rows[1:]


def test_stats_keys_over_all_elements(tmp_path):
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(3, 2)), rng.normal(size=(3, 2))
    logger = Logger(tmp_path, show_table=False)
    logger.store("train/action", a, stats=True)
    logger.store("train/action", torch.as_tensor(b, dtype=torch.float64), stats=True)
    logger.store("critic/loss", 1.0)
    logger.store("critic/loss", np.array([2.0, 6.0]))
    row = logger.dump()

    both = np.concatenate([a.ravel(), b.ravel()])
    assert both.size == 12
    assert row["train/action/mean"] == pytest.approx(np.mean(both), abs=1e-12)
    assert row["train/action/std"] == pytest.approx(np.std(both), abs=1e-12)
    assert row["train/action/min"] == np.min(both)
    assert row["train/action/max"] == np.max(both)
    assert row["train/action/size"] == 2
    assert "train/action" not in row
    assert row["critic/loss"] == pytest.approx(3.0)  # mean over all elements: (1 + 2 + 6) / 3
    assert all(isinstance(value, float) for value in row.values())

    header, rows = read_csv(tmp_path)
    assert header == sorted(header) == list(row)
    assert float(rows[0][header.index("train/action/std")]) == row["train/action/std"]  # repr-exact


def test_tensor_with_grad_is_converted_without_warning(tmp_path):
    logger = Logger(tmp_path, show_table=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        logger.store("actor/loss", torch.tensor([1.0, 2.0], requires_grad=True) * 2)
        row = logger.dump()
    assert row["actor/loss"] == pytest.approx(3.0)


def test_new_and_missing_keys(tmp_path, capsys):
    logger = Logger(tmp_path, show_table=False)
    logger.store("train/steps", 10)
    logger.store("b/x", 1.5)
    first = logger.dump()
    assert list(first) == ["b/x", "train/steps"]
    assert capsys.readouterr().out == ""

    logger.store("train/steps", 20)
    logger.store("a/y", 2.5)  # new key: header rewritten, old row gets an empty cell
    second = logger.dump()
    assert "Logging new keys ['a/y']" in capsys.readouterr().out
    assert second == {"a/y": 2.5, "b/x": None, "train/steps": 20.0}

    logger.store("train/steps", 30)
    logger.dump()

    header, rows = read_csv(tmp_path)
    assert header == ["a/y", "b/x", "train/steps"]
    assert rows == [["", "1.5", "10.0"], ["2.5", "", "20.0"], ["", "", "30.0"]]


def test_resume_appends_and_refuses_to_clobber(tmp_path):
    logger = Logger(tmp_path, show_table=False)
    logger.store("b", 1.0)
    logger.store("c", 2.0)
    logger.dump()
    logger.close()

    with pytest.raises(FileExistsError, match="log.csv"):
        Logger(tmp_path, show_table=False)
    assert read_csv(tmp_path)[1] == [["1.0", "2.0"]]  # untouched by the refused run

    resumed = Logger(tmp_path, resume=True, show_table=False)
    resumed.store("c", 3.0)
    assert resumed.dump() == {"b": None, "c": 3.0}  # header columns known from the file
    resumed.store("a", 4.0)
    resumed.dump()
    header, rows = read_csv(tmp_path)
    assert header == ["a", "b", "c"]
    assert rows == [["", "1.0", "2.0"], ["", "", "3.0"], ["4.0", "", ""]]


def test_resume_drops_a_partial_last_line(tmp_path):
    (tmp_path / "log.csv").write_text("a,b\n1.0,2.0\n3.0,")
    logger = Logger(tmp_path, resume=True, show_table=False)
    logger.store("a", 5.0)
    logger.store("b", 6.0)
    logger.dump()
    assert read_csv(tmp_path) == (["a", "b"], [["1.0", "2.0"], ["5.0", "6.0"]])


def test_config_yaml(tmp_path):
    config = {"seed": 3, "agent": "tonic_trl.agents.PPO()", "header": None, "parallel": 2}
    Logger(tmp_path / "run", config=config)
    text = (tmp_path / "run" / "config.yaml").read_text()
    assert yaml.safe_load(text) == config
    assert text.index("agent") < text.index("header") < text.index("parallel") < text.index("seed")
    assert not (tmp_path / "run" / "log.csv").exists()

    Logger(tmp_path / "no_config")
    assert os.listdir(tmp_path / "no_config") == []


def test_format_table_exact():
    row = {"test/episode_score/mean": 1234.5678, "train/steps": 20000, "actor/loss": None}
    expected = "\n".join([
        "actor",
        "  loss" + " " * 50 + "None",
        "test",
        "  episode score",
        "    mean" + " " * 44 + "1.23e+03",
        "train",
        "  steps" + " " * 47 + "20,000",
    ])
    table = format_table(row)
    assert table == expected
    assert [len(line) for line in table.splitlines()] == [5, 60, 4, 15, 60, 5, 60]
    assert format_table({"x": 0.5}, width=10) == "x" + " " + "     0.5"  # 8.3g pads to 8


def test_format_table_shared_prefixes_printed_once():
    row = {"train/action/max": 1.0, "train/action/min": -1.0, "train/episodes": 3, "test/action/max": 2.0}
    lines = format_table(row, width=30).splitlines()
    assert [line for line in lines if not line.strip()[-1].isdigit()] == ["test", "  action", "train", "  action"]
    assert lines[-1] == "  episodes" + " " * 19 + "3"
    assert all(len(line) == 30 for line in lines if line[-1].isdigit())


def test_dump_prints_table_without_colours(tmp_path, capsys):
    logger = Logger(tmp_path)
    logger.store("train/steps", 5)
    logger.dump()
    out = capsys.readouterr().out
    assert out == "\n" + format_table({"train/steps": 5.0}) + "\n\n"
    assert "\033" not in out


def test_show_progress_two_epochs(tmp_path, capsys):
    logger = Logger(tmp_path, show_table=False)
    steps = 0
    for epoch in range(2):
        for epoch_steps in range(1, 11):
            steps += 1
            logger.show_progress(steps, epoch_steps, epoch_limit=10, total_limit=20)
        bar = logger._bar
        assert bar.n == 10 and bar.total == 10
        assert "epoch 0:00:00" in bar.postfix and "total 0:00:00" in bar.postfix
        logger.store("train/steps", steps)
        logger.dump()
        assert logger._bar is None and bar.disable  # closed
    logger.show_progress(21, 1, 10, 30)
    logger.close()
    assert logger._bar is None
    assert read_csv(tmp_path)[1] == [["10.0"], ["20.0"]]


def test_helpers(capsys):
    Logger.log("hello")
    Logger.warning("careful")
    Logger.error("broken")
    captured = capsys.readouterr()
    assert captured.out == "hello\nWarning: careful\n"
    assert captured.err == "Error: broken\n"


def test_wandb_missing_raises(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "wandb", None)  # makes `import wandb` fail
    with pytest.raises(ImportError, match="pip install wandb"):
        Logger(tmp_path, wandb=True)
    logger = Logger(tmp_path / "plain", show_table=False)  # wandb=False never imports it
    logger.store("x", 1.0)
    logger.dump()
    logger.close()


def test_wandb_offline(tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    for name, value in {"WANDB_MODE": "offline", "WANDB_SILENT": "true", "WANDB_CONSOLE": "off",
                        "WANDB_DIR": str(tmp_path), "WANDB_CONFIG_DIR": str(tmp_path / "config"),
                        "WANDB_CACHE_DIR": str(tmp_path / "cache"),
                        "WANDB_DATA_DIR": str(tmp_path / "data")}.items():
        monkeypatch.setenv(name, value)
    run_path = tmp_path / "run"
    logger = Logger(run_path, config={"seed": 0}, wandb={"project": "test"}, show_table=False)
    for steps in (100, 200):
        logger.store("train/steps", steps)
        logger.store("test/episode_score", [1.0, 2.0], stats=True)
        logger.dump()
    logger.store("train/steps", 300)  # the stats key is missing: None must not reach wandb
    logger.dump()
    logger.close()
    runs = [name for name in os.listdir(run_path / "wandb") if name.startswith("offline-run-")]
    assert len(runs) == 1
    assert any(name.endswith(".wandb") for name in os.listdir(run_path / "wandb" / runs[0]))
    assert len(read_csv(run_path)[1]) == 3


def test_show_progress_keeps_its_total_when_a_batch_overshoots_the_epoch(tmp_path):
    """Batches of 300 steps in epochs of 1,000: the epoch ends at 1,200; the bar stays at its
    total, full, instead of dropping the total (tqdm does above it)."""
    logger = Logger(tmp_path, show_table=False)
    for steps in (300, 600, 900, 1200):
        logger.show_progress(steps, steps, epoch_limit=1000, total_limit=1500)
    bar = logger._bar
    assert bar.total == 1000 and bar.n == 1000
    assert "/1000" in str(bar)  # the total is still shown
    logger.close()
