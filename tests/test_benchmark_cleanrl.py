"""benchmark/peers/cleanrl_atari.py's stand-ins: tyro's flags, gymnasium 0.29's vector infos, the CSV writer."""

import csv
import dataclasses

import gymnasium
import numpy as np
import pytest

from benchmark.peers import cleanrl_atari


@dataclasses.dataclass
class Args:
    env_id: str = "BreakoutNoFrameskip-v4"
    total_timesteps: int = 100
    learning_rate: float = 2.5e-4
    cuda: bool = True
    anneal_lr: bool = True
    target_kl: float = None


def test_flags_are_read_as_tyro_reads_them():
    args = cleanrl_atari.tyro_cli(Args, ["--env-id", "PongNoFrameskip-v4", "--total-timesteps", "2048",
                                         "--learning_rate", "1e-3", "--no-cuda", "--anneal-lr", "False",
                                         "--target-kl", "0.02"])
    assert args == Args("PongNoFrameskip-v4", 2048, 1e-3, False, False, 0.02)
    assert cleanrl_atari.tyro_cli(Args, ["--cuda", "--target-kl", "None"]) == Args()


@pytest.mark.parametrize("flags, message", [(["--steps", "3"], "no flag '--steps'"),
                                            (["--total-timesteps"], "--total-timesteps needs a value")])
def test_a_wrong_flag_is_one_line(flags, message):
    with pytest.raises(SystemExit, match=message):
        cleanrl_atari.tyro_cli(Args, flags)


def test_the_vector_env_reports_finished_episodes_as_gymnasium_0_29():
    vector = cleanrl_atari._same_step_vector_env(gymnasium)(
        [lambda: gymnasium.wrappers.RecordEpisodeStatistics(gymnasium.make("CartPole-v1")) for _ in range(3)])
    observations, _ = vector.reset(seed=0)
    lengths, reported = np.zeros(3, int), []
    for _ in range(200):
        observations, _, terminations, truncations, infos = vector.step(np.ones(3, int))  # always right: short episodes
        lengths += 1
        finished = terminations | truncations
        if finished.any():
            assert [info is not None for info in infos["final_info"]] == list(finished)
            for index in np.flatnonzero(finished):
                assert infos["final_info"][index]["episode"]["l"] == lengths[index]
                reported.append(index)
            lengths[finished] = 0
            assert vector.observation_space.contains(observations)  # the reset came in the same step
    assert set(reported) == {0, 1, 2}


def test_the_writer_appends_rows_with_cpu_time(tmp_path, monkeypatch):
    monkeypatch.setattr(cleanrl_atari.SummaryWriter, "folder", str(tmp_path))
    writer = cleanrl_atari.SummaryWriter("runs/ignored")
    writer.add_scalar("charts/SPS", 12.5, 1024)
    writer.add_text("hyperparameters", "|param|value|")
    writer.close()
    with open(tmp_path / "scalars.csv", newline="") as file:
        rows = list(csv.DictReader(file))
    assert [(row["step"], row["tag"], float(row["value"])) for row in rows] == [("1024", "charts/SPS", 12.5)]
    assert float(rows[0]["cpu_seconds"]) > 0
    assert (tmp_path / "hyperparameters.txt").read_text() == "|param|value|"
