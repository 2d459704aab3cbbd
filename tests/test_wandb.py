"""Weights & Biases through `python -m tonic_trl.train`, offline (no network, no account):
`--wandb offline` without WANDB_MODE, the run id kept in the run folder, and a resume that
continues the same W&B run with its config and steps that only go forward.

The offline run files (`wandb/offline-run-*/run-<id>.wandb`) are read back with a small
reader of their record format (W&B's LevelDB-style log of protobuf records)."""

import glob
import os
import re
import struct
import time

import pytest
import yaml

from tonic_trl.train import main

from helpers import in_tmp_path, read_log  # noqa: F401  (in_tmp_path: a fixture)

wandb = pytest.importorskip("wandb")
from wandb.proto import wandb_internal_pb2  # noqa: E402

PATH = os.path.join("Pendulum-v1", "NormalRandom", "0")


def trainer(steps):
    return (f"tonic_trl.Trainer(steps={steps}, epoch_steps=500, save_steps=500, test_episodes=1, "
            "show_progress=False)")


def wandb_records(path):
    """The protobuf records of a .wandb file: a 7-byte header (':W&B', magic, version), then
    32 KiB blocks of chunks, each with a 7-byte header (crc32, length, type: full, first,
    middle or last piece of a record)."""
    with open(path, "rb") as file:
        data = file.read()
    assert data[:4] == b":W&B", path
    position, pending, block = 7, b"", 32768
    while position + 7 <= len(data):
        left = block - position % block
        if left < 7:  # a block's tail too short for a chunk header is padding
            position += left
            continue
        _, length, kind = struct.unpack("<IHB", data[position:position + 7])
        if length == 0 and kind == 0:
            position += left
            continue
        chunk, position = data[position + 7:position + 7 + length], position + 7 + length
        if kind == 1:
            yield _parse(chunk)
        elif kind == 2:
            pending = chunk
        elif kind == 3:
            pending += chunk
        elif kind == 4:
            yield _parse(pending + chunk)


def _parse(data):
    record = wandb_internal_pb2.Record()
    record.ParseFromString(data)
    return record


def read_run(file):
    run, steps, ended = None, [], False
    for record in wandb_records(file):
        kind = record.WhichOneof("record_type")
        if kind == "run":
            run = record.run
        elif kind == "history":
            steps.append(record.history.step.num)
        ended = ended or kind == "exit"
    return run, steps, ended


def offline_runs(path, timeout=60):
    """[(folder, run record, history steps)] of the offline runs under path/wandb, oldest first.
    W&B's service process writes the file after `finish()` returns: wait for its exit record."""
    runs = []
    for folder in sorted(glob.glob(os.path.join(path, "wandb", "offline-run-*"))):
        (file,) = glob.glob(os.path.join(folder, "run-*.wandb"))
        deadline = time.monotonic() + timeout
        run, steps, ended = read_run(file)
        while not ended and time.monotonic() < deadline:
            time.sleep(0.2)
            run, steps, ended = read_run(file)
        assert ended, f"{file} has no exit record after {timeout} s"
        runs.append((folder, run, steps))
    return runs


@pytest.fixture
def wandb_offline_home(tmp_path, monkeypatch):
    """W&B's folders in tmp_path, no API key, no WANDB_MODE: offline comes from the flag only."""
    for variable in ("WANDB_CACHE_DIR", "WANDB_CONFIG_DIR", "WANDB_DATA_DIR", "WANDB_ARTIFACT_DIR"):
        monkeypatch.setenv(variable, str(tmp_path / variable.lower()))
    for variable in ("WANDB_MODE", "WANDB_API_KEY", "WANDB_DIR", "WANDB_PROJECT", "WANDB_ENTITY",
                     "WANDB_RUN_ID", "WANDB_RESUME"):
        monkeypatch.delenv(variable, raising=False)
    monkeypatch.setenv("WANDB_SILENT", "true")


def test_offline_run_and_resume_continue_one_wandb_run(in_tmp_path, wandb_offline_home):
    flags = ["--agent", "tonic_trl.agents.NormalRandom()", "--environment", "tonic_trl.envs.Gym('Pendulum-v1')"]
    assert main([*flags, "--trainer", trainer(1000), "--wandb", "offline", "--wandb_project", "tests"]) == 0
    record = yaml.safe_load(open(os.path.join(PATH, "wandb.yaml")))
    assert record["mode"] == "offline" and record["project"] == "tests" and record["last_step"] == 1000
    assert record["group"] == "Pendulum-v1/NormalRandom" and record["name"] == "Pendulum-v1/NormalRandom/0"
    run_id = record["id"]

    # The resume from step 500 writes the row of step 1000 again in log.csv, but W&B has it already.
    assert main(["--path", PATH, "--trainer", trainer(2000), "--checkpoint", "500"]) == 0
    assert [float(row["train/steps"]) for row in read_log(PATH)] == [500, 1000, 1500, 2000]
    runs = offline_runs(PATH)
    assert len(runs) == 2, "the resume logged nothing to W&B"
    assert {run.run_id for _, run, _ in runs} == {run_id}
    # W&B names a run's folder offline-run-<time>-<id>, plus "-<n>" when that name exists already
    # (a resume within the same second as the first run).
    named = re.compile(rf"offline-run-\d{{8}}_\d{{6}}-{re.escape(run_id)}(-\d+)?")
    assert all(named.fullmatch(os.path.basename(folder)) for folder, _, _ in runs), [f for f, _, _ in runs]
    assert all(run.project == "tests" and run.run_group == "Pendulum-v1/NormalRandom" for _, run, _ in runs)
    # The resumed W&B run has the run's config.
    config_keys = {item.key for item in runs[1][1].config.update}
    assert {"agent", "environment", "trainer", "resolved"} <= config_keys
    steps = [step for _, _, run_steps in runs for step in run_steps]
    assert [run_steps for _, _, run_steps in runs] == [[500, 1000], [1500, 2000]]
    assert steps == sorted(set(steps))  # strictly increasing across the resume
    assert yaml.safe_load(open(os.path.join(PATH, "wandb.yaml")))["last_step"] == 2000
