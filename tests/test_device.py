"""The `device` option: every tensor an agent creates is on its device, the whole loop runs
with an explicit device, and checkpoints load on another device (all on the CPU).

A CPU-only machine has two devices, "cpu" and "meta". The tensor check trains agents placed
on "cpu" while every call into the agent and the trainer's bookkeeping runs with "meta" as
the default device: a tensor created without an explicit device lands on meta, and the first
operation that mixes it with the agent's CPU tensors (or reads it) fails. What stays outside
(TorchRL's own code, which the agent does not control):
- the envs and the collector, which stay on the CPU by design (the env's tensors are the CPU's);
- TorchRL's `RoundRobinWriter.write_at`, which converts its index with `torch.as_tensor`
  (the default device) and reads its largest value on the host (a TorchRL sync once per batch).
"""

import os

import pytest
import torch
import yaml
from tensordict.nn import TensorDictModuleBase
from torchrl.data import RoundRobinWriter

from tonic_trl import Trainer, agents, checkpoint, devices, envs, explorations, replays
from tonic_trl.logger import Logger
from tonic_trl.play import main as play_main
from tonic_trl.train import main

from helpers import in_tmp_path, one_thread, read_log, without_time  # noqa: F401 (fixtures)
from test_resume_matrix import AGENTS, check_exact_resume, flags

PENDULUM = "tonic_trl.envs.Gym('Pendulum-v1', max_episode_steps=50)"


def small_buffer(return_steps=1):
    return replays.Buffer(size=5000, return_steps=return_steps, batch_iterations=2, batch_size=16,
                          steps_before_batches=100, steps_between_batches=25)


MAKE = {
    "TD3": lambda: agents.TD3(replay=small_buffer(), device="cpu",
                              exploration=explorations.NormalActionNoise(start_steps=100)),
    "SAC": lambda: agents.SAC(replay=small_buffer(), device="cpu",
                              exploration=explorations.NoActionNoise(start_steps=100)),
    "D4PG": lambda: agents.D4PG(replay=small_buffer(3), device="cpu",
                                exploration=explorations.OrnsteinUhlenbeckActionNoise(start_steps=100)),
    "MPO": lambda: agents.MPO(replay=small_buffer(3), device="cpu"),
    "PPO": lambda: agents.PPO(replay=replays.Segment(size=50, batch_iterations=3), device="cpu"),
    "TRPO": lambda: agents.TRPO(replay=replays.Segment(size=50, batch_iterations=3), device="cpu"),
    "OrnsteinUhlenbeck": lambda: agents.OrnsteinUhlenbeck(device="cpu"),
    "PPO-CartPole": lambda: agents.PPO(replay=replays.Segment(size=50, batch_iterations=3), device="cpu"),
    "DQN": lambda: agents.DQN(replay=small_buffer(3), device="cpu", exploration=explorations.EpsilonGreedy(
        epsilon_start=1.0, epsilon_end=0.1, annealing_steps=200, start_steps=100)),
    "DecQN": lambda: agents.DecQN(replay=small_buffer(3), device="cpu", exploration=explorations.EpsilonGreedy(
        epsilon_start=0.1, epsilon_end=0.1, annealing_steps=0, start_steps=100)),
}
ENVIRONMENT = {"DQN": "CartPole-v1", "PPO-CartPole": "CartPole-v1"}  # the others: Pendulum-v1


def with_default_device(owner, name, device):
    method = getattr(owner, name)

    def wrapped(*arguments, **keywords):
        with torch.device(device):
            return method(*arguments, **keywords)
    setattr(owner, name, wrapped)


def train_with_meta_default(agent, monkeypatch, path, name="Pendulum-v1"):
    """300 steps of `agent` (placed on the CPU) with "meta" as the default device in every call
    into the agent (initialize, update, acting, state dicts) and in the trainer's records and saves."""
    # TorchRL's writer: torch.as_tensor(index) on the default device, then index.max().item().
    monkeypatch.setattr(RoundRobinWriter, "write_at", _on_cpu(RoundRobinWriter.write_at))
    environment = envs.Gym(name, max_episode_steps=50)
    test_environment = envs.Gym(name, max_episode_steps=50)
    try:
        for name in ("initialize", "update", "state_dict", "load_state_dict"):
            with_default_device(agent, name, "meta")
        agent.initialize(environment.observation_spec, environment.action_spec, seed=0)
        for policy in {id(agent.policy): agent.policy, id(agent.test_policy): agent.test_policy}.values():
            with_default_device(policy, "forward", "meta")
        trainer = Trainer(steps=300, epoch_steps=150, save_steps=150, test_episodes=1, show_progress=False)
        for name in ("_record_collection", "_record_metrics", "save"):
            with_default_device(trainer, name, "meta")
        trainer.initialize(agent, environment, test_environment, Logger(path), path)
        trainer.run()
    finally:
        environment.close()
        test_environment.close()


def _on_cpu(function):
    def wrapped(*arguments, **keywords):
        with torch.device("cpu"):
            return function(*arguments, **keywords)
    return wrapped


@pytest.mark.parametrize("name", MAKE)
def test_every_tensor_an_agent_creates_is_on_its_device(in_tmp_path, monkeypatch, name):
    agent = MAKE[name]()
    train_with_meta_default(agent, monkeypatch, "run", ENVIRONMENT.get(name, "Pendulum-v1"))
    rows = read_log("run")
    assert [float(row["train/steps"]) for row in rows] == [150, 150 * 2]
    state = checkpoint.load(checkpoint.path_for("run", 300))
    tensors = [value for value in _leaves(state["agent"]) if torch.is_tensor(value)]
    assert tensors and all(tensor.device.type == "cpu" for tensor in tensors)
    if name not in ("OrnsteinUhlenbeck",):
        model = agent.model
        assert all(tensor.device.type == "cpu" for tensor in (*model.parameters(), *model.buffers()))


class _DevicelessNoise(explorations.NormalActionNoise):
    """An exploration that draws its noise on the default device (a bug the check must catch)."""

    def noisy(self, actions, tensordict):
        return actions + self.scale * torch.randn(actions.shape)


def test_the_check_catches_a_tensor_created_without_a_device(in_tmp_path, monkeypatch):
    agent = agents.TD3(replay=small_buffer(), device="cpu", exploration=_DevicelessNoise(start_steps=100))
    with pytest.raises((RuntimeError, NotImplementedError)):
        train_with_meta_default(agent, monkeypatch, "run")


def _leaves(state):
    if isinstance(state, dict):
        for value in state.values():
            yield from _leaves(value)
    elif isinstance(state, (list, tuple)):
        for value in state:
            yield from _leaves(value)
    else:
        yield state


# The whole loop (train, checkpoint, resume, play) with --device cpu, one agent per family. PPO
# and SAC are slow: their exact resume is test_resume_matrix's, their placement on the device
# test_every_tensor_an_agent_creates_is_on_its_device's, the --device records TD3's here.
@pytest.mark.parametrize("agent", ["NormalRandom", pytest.param("PPO", marks=pytest.mark.slow), "TD3",
                                   pytest.param("SAC", marks=pytest.mark.slow)])
def test_whole_loop_with_an_explicit_cpu_device(in_tmp_path, monkeypatch, agent):
    import test_resume_matrix
    monkeypatch.setattr(test_resume_matrix, "flags", lambda *arguments: [*flags(*arguments), "--device", "cpu"])
    check_exact_resume(agent, "1x1", "stop")
    part = os.path.join("Pendulum-v1", "part", "0")
    with open(os.path.join(part, "config.yaml")) as file:
        config = yaml.safe_load(file)
    assert config["device"] == "cpu" and config["resolved"]["device"] == "cpu"
    assert config["resumes"][0]["device"] == "cpu"
    assert play_main(["--path", part, "--episodes", "1", "--device", "cpu"]) == 0


def test_the_trainer_refuses_a_device_other_than_the_agents():
    environment = envs.Gym("Pendulum-v1", max_episode_steps=50)
    try:
        agent = agents.UniformRandom(device="cpu")
        agent.initialize(environment.observation_spec, environment.action_spec, seed=0)
        with pytest.raises(ValueError, match="the trainer's device is meta, the agent's cpu"):
            Trainer(device="meta").initialize(agent, environment)
        trainer = Trainer()
        trainer.initialize(agent, environment)
        assert trainer.device == torch.device("cpu")
    finally:
        environment.close()


@pytest.mark.parametrize("device", ["banana", "cuda:7"])
def test_resolve_refuses_a_missing_device(device):
    if device.startswith("cuda") and torch.cuda.device_count() > 7:
        pytest.skip("this machine has that device")
    with pytest.raises(devices.DeviceError, match=repr(device)):
        devices.resolve(device)


def test_resolve():
    assert devices.resolve(None) == devices.resolve("cpu") == torch.device("cpu")
    assert devices.resolve("auto") == (torch.device("cuda", torch.cuda.current_device())
                                       if torch.cuda.is_available() else torch.device("cpu"))


# Checkpoints across devices.
def tiny_td3_run(name, *extra):
    agent = ("tonic_trl.agents.TD3(replay=tonic_trl.replays.Buffer(size=5000, batch_iterations=2, batch_size=16, "
             "steps_before_batches=100, steps_between_batches=25), "
             "exploration=tonic_trl.explorations.NormalActionNoise(start_steps=100))")
    trainer = "tonic_trl.Trainer(steps=400, epoch_steps=100, save_steps=200, test_episodes=1, show_progress=False)"
    return ["--agent", agent, "--environment", PENDULUM, "--trainer", trainer, "--name", name, *extra]


def test_checkpoint_tensors_land_on_map_location(in_tmp_path):
    assert main(tiny_td3_run("run", "--device", "cpu")) == 0
    path = checkpoint.path_for(os.path.join("Pendulum-v1", "run", "0"), 400)
    on_meta = checkpoint.load(path, map_location="meta")  # a stand-in for another device
    tensors = [value for value in _leaves(on_meta["agent"]) if torch.is_tensor(value)]
    assert tensors and all(tensor.device.type == "meta" for tensor in tensors)
    state = checkpoint.load(path, map_location="cpu")
    assert state["device"] == "cpu"
    environment = envs.Gym("Pendulum-v1", max_episode_steps=50)
    try:
        agent = agents.TD3(device="cpu")
        agent.initialize(environment.observation_spec, environment.action_spec, seed=1)
        agent.load_state_dict(state["agent"])
        for key, value in agent.model.state_dict().items():
            assert torch.equal(value, state["agent"]["model"][key]), key
    finally:
        environment.close()


def _as_if_from_cuda(state):
    """The state as a CUDA run saves it: its device, and every torch generator state in the
    CUDA (Philox) format, 16 bytes instead of the CPU's 5056."""
    cpu_state = torch.Generator().get_state()
    cuda_like = torch.zeros(16, dtype=torch.uint8)
    if isinstance(state, dict):
        return {key: _as_if_from_cuda(value) for key, value in state.items()}
    if isinstance(state, list):
        return [_as_if_from_cuda(value) for value in state]
    if torch.is_tensor(state) and state.dtype == torch.uint8 and state.shape == cpu_state.shape:
        return cuda_like
    return state


def test_resume_and_play_a_run_trained_on_another_device(in_tmp_path, capsys):
    assert main(tiny_td3_run("run", "--before_training", "trainer.register_hook('checkpoint', "
                             "lambda trainer, path: trainer.stop())")) == 0
    run = os.path.join("Pendulum-v1", "run", "0")
    step = checkpoint.available_steps(run)[-1]
    path = checkpoint.path_for(run, step)
    state = checkpoint.load(path)
    state = {**_as_if_from_cuda(state), "device": "cuda:0", "rng": state["rng"], "env": state["env"],
             "test_env": state["test_env"]}
    torch.save(state, path)
    config_file = os.path.join(run, "config.yaml")
    with open(config_file) as file:
        config = yaml.safe_load(file)
    config["resolved"]["device"] = "cuda:0"
    with open(config_file, "w") as file:
        yaml.safe_dump(config, file)

    capsys.readouterr()
    if not torch.cuda.is_available():  # the recorded device is not here: one line, exit 2
        assert main(["--path", run]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("Error: --device:") and "cuda:0" in err
    assert main(["--path", run, "--device", "cpu"]) == 0
    out = capsys.readouterr().out
    assert "resuming a run trained on cuda:0 on cpu" in out and "not exactly" in out
    assert [float(row["train/steps"]) for row in read_log(run)] == [100, 200, 300, 400]
    assert play_main(["--path", run, "--episodes", "1", "--checkpoint", str(step)]) == 0


# A replay left out of the checkpoints.
def test_resume_without_the_replay_says_it_is_not_exact(in_tmp_path, capsys):
    agent = ("tonic_trl.agents.TD3(replay=tonic_trl.replays.Buffer(size=5000, batch_iterations=2, batch_size=16, "
             "steps_before_batches=100, steps_between_batches=25, checkpoint=False), "
             "exploration=tonic_trl.explorations.NormalActionNoise(start_steps=100))")
    trainer = "tonic_trl.Trainer(steps=400, epoch_steps=100, save_steps=200, test_episodes=1, show_progress=False)"
    full = ["--agent", agent, "--environment", PENDULUM, "--trainer", trainer]
    assert main([*full, "--name", "full"]) == 0
    stop = "trainer.register_hook('checkpoint', lambda trainer, path: trainer.stop())"
    assert main([*full, "--name", "part", "--before_training", stop]) == 0
    part = os.path.join("Pendulum-v1", "part", "0")
    assert checkpoint.load(checkpoint.path_for(part, 200))["agent"]["replay"]["data"] is None
    capsys.readouterr()
    assert main(["--path", part]) == 0
    warnings = [line for line in capsys.readouterr().out.splitlines() if "replay is not in the checkpoints" in line]
    assert len(warnings) == 1 and "not continue exactly" in warnings[0]
    rows = read_log(part)
    assert [float(row["train/steps"]) for row in rows] == [100, 200, 300, 400]
    reference = without_time(read_log(os.path.join("Pendulum-v1", "full", "0")))
    assert without_time(rows)[:2] == reference[:2]  # the same until the checkpoint, then not
    assert without_time(rows)[2:] != reference[2:]
