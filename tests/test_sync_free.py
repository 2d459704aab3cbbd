"""No host reads in the update on a GPU, checked on the CPU.

On CUDA every value read on the host (`.item()`, `bool()`, `float()`, a Python branch on a
tensor, `.tolist()`, `.numpy()`, `.cpu()`, and ops whose output shape depends on the data:
`nonzero`, boolean-mask indexing, `unique`, ...) waits for the device to finish the work queued
so far. `HostReads` records each one on a CPU-only machine: a TorchDispatchMode sees the ops
that read (`aten._local_scalar_dense` is what `.item()`, `bool()`, `float()`, `int()` and
`__index__` call), and the Tensor methods that copy to the host without an op are patched.
A device-to-host copy written as `.to("cpu")` is invisible here (the agent is on the CPU).

Each agent runs in its CUDA configuration (the device-side paths forced by their options) and
its `update` must make no read outside the listed boundary reads: TorchRL's, once per
collected batch before the iterations, and PPO's count of trained iterations, once per segment
after them. The device paths must give the same parameters, optimizer states and metrics as
the host reads, bitwise, on the CPU.
"""

import os
import tempfile

import pytest
import torch

from tonic_trl import Trainer, agents, devices, envs, explorations, losses, optimizers, replays
from tonic_trl.logger import Logger
from tonic_trl.train import main

from helpers import HostReads, assert_same, in_tmp_path, one_thread, read_log, without_time  # noqa: F401 (fixtures)
from test_on_policy import PENDULUM, collected_batch, initialized, trpo_problem

def small_buffer(return_steps=1, sampler=None):
    return replays.Buffer(size=5000, return_steps=return_steps, batch_iterations=3, batch_size=16,
                          steps_before_batches=100, steps_between_batches=50, sampler=sampler)


def segment():
    return replays.Segment(size=100, batch_iterations=4)


# Each agent in its CUDA configuration: the device-side paths forced by their options.
CUDA_CONFIGURATION = {
    "A2C": lambda: agents.A2C(replay=segment(), skip_on_device=True),
    "PPO": lambda: agents.PPO(replay=segment(), stop_on_device=True, skip_on_device=True),
    "PPO-minibatches": lambda: agents.PPO(replay=replays.Segment(size=100, batch_iterations=2, batch_size=50),
                                          stop_on_device=True, skip_on_device=True),
    "TRPO": lambda: agents.TRPO(replay=segment(),
                                actor_optimizer=lambda p: losses.ConjugateGradient(p, on_device=True)),
    "DDPG": lambda: agents.DDPG(replay=small_buffer()),
    "TD3": lambda: agents.TD3(replay=small_buffer(), exploration=explorations.NormalActionNoise(start_steps=100)),
    "D4PG": lambda: agents.D4PG(replay=small_buffer(3)),
    "TD4": lambda: agents.TD4(replay=small_buffer(3)),
    "SAC": lambda: agents.SAC(replay=small_buffer(), exploration=explorations.NoActionNoise(start_steps=100)),
    "SAC-auto": lambda: agents.SAC(replay=small_buffer(), alpha="auto"),
    "MPO": lambda: agents.MPO(replay=small_buffer(3)),
    "DQN": lambda: agents.DQN(replay=small_buffer(3)),
    "DecQN": lambda: agents.DecQN(replay=small_buffer(3)),
    "D4PG-PER": lambda: agents.D4PG(replay=small_buffer(3, replays.PrioritizedSampler(5000, alpha=0.6, beta=0.4))),
    "PPO-CartPole": lambda: agents.PPO(replay=segment(), stop_on_device=True, skip_on_device=True),
    "A2C-CartPole": lambda: agents.A2C(replay=segment(), skip_on_device=True),
    "TRPO-CartPole": lambda: agents.TRPO(replay=segment(),
                                         actor_optimizer=lambda p: losses.ConjugateGradient(p, on_device=True)),
}
ENVIRONMENT = {name: "CartPole-v1" for name in ("DQN", "PPO-CartPole", "A2C-CartPole", "TRPO-CartPole")}


def reads_per_update(agent, name="Pendulum-v1", steps=200, inserted=None):
    """Trains `agent` for `steps` and returns, per `update` call, its HostReads; `inserted(agent)`
    may change the agent after its initialization (a control)."""
    environment, test_environment = envs.Gym(name, max_episode_steps=50), envs.Gym(name, max_episode_steps=50)
    records, update = [], agent.update

    def watched(batch, total):
        with HostReads() as reads:
            metrics = update(batch, total)
        records.append(reads)
        return metrics
    try:
        agent.initialize(environment.observation_spec, environment.action_spec, seed=0)
        if inserted is not None:
            inserted(agent)
        agent.update = watched
        trainer = Trainer(steps=steps, epoch_steps=steps, save_steps=10 * steps, test_episodes=0,
                          show_progress=False)
        path = tempfile.mkdtemp(dir=".")
        trainer.initialize(agent, environment, test_environment, Logger(path, show_table=False), path)
        trainer.run()
    finally:
        environment.close()
        test_environment.close()
    return records


@pytest.mark.parametrize("name", [pytest.param(name, marks=pytest.mark.xfail(
    strict=True, reason="TorchRL's PrioritizedSampler reads the trees' total and minimum and the "
    "largest priority on the host at every sampled and updated batch")) if name == "D4PG-PER" else name
    for name in CUDA_CONFIGURATION])
def test_the_update_makes_no_host_read_in_its_cuda_configuration(in_tmp_path, name):
    records = reads_per_update(CUDA_CONFIGURATION[name](), ENVIRONMENT.get(name, "Pendulum-v1"))
    assert len(records) >= 2
    reads = [read for record in records for read in record.reads]
    assert not reads, f"{name}: host reads in the update: {reads[:5]}"
    if name.startswith("PPO"):  # the one read after the iterations, none inside them
        assert [record.boundary.get("ppo_count") for record in records] == [1] * len(records)


def test_the_default_cpu_paths_read_on_the_host(in_tmp_path):
    """The CPU defaults keep Tonic's host reads (cheaper there): the detector sees them."""
    skip = "a2c.py:_zero_advantage_skip"
    for make, expected in ((lambda: agents.PPO(replay=segment()), {"ppo.py:_update_actor_critic", skip}),
                           (lambda: agents.A2C(replay=segment()), {skip}),
                           (lambda: agents.TRPO(replay=segment()), {"trpo.py:step"})):
        reads = [where.split(" <- ")[0] for record in reads_per_update(make(), steps=200)
                 for _, where in record.reads]
        assert set(reads) == expected, reads[:3]


def _loss(output):
    return output["loss_qvalue"].detach()


def _branch(output):
    return output if _loss(output) > 0 else output


CONTROLS = {"item": lambda output: _loss(output).item() and output,
            "branch": _branch,
            "float": lambda output: float(_loss(output)) and output,
            "index": lambda output: [output, output][_loss(output).long() * 0],
            "tolist": lambda output: _loss(output).tolist() and output,
            "numpy": lambda output: _loss(output).numpy() is not None and output,
            "cpu": lambda output: _loss(output).cpu() is not None and output,
            "nonzero": lambda output: _loss(output).reshape(1).nonzero() is not None and output,
            "mask": lambda output: _loss(output).reshape(1)[_loss(output).reshape(1) > 0] is not None and output}


@pytest.mark.parametrize("control", CONTROLS)
def test_the_detector_catches_a_read_inserted_in_the_update_loop(in_tmp_path, control):
    """A control: one read inserted after each critic loss of TD3 (every batch of the phase)."""
    def inserted(agent):
        critic_loss = agent.loss.critic_loss
        agent.loss.critic_loss = lambda batch: CONTROLS[control](critic_loss(batch))

    records = reads_per_update(CUDA_CONFIGURATION["TD3"](), steps=150, inserted=inserted)
    reads = [where for record in records for _, where in record.reads]
    assert reads and all("test_sync_free.py" in where for where in reads), reads[:3]
    assert len(reads) == 3 * 2  # batch_iterations per phase, 2 phases (at steps 100 and 150)


def test_the_detector_catches_a_read_in_ppos_iterations_next_to_its_boundary(in_tmp_path):
    """A second control, where a boundary read is allowed: a read inside PPO's device-side
    iterations (an .item() of each actor step's KL) is not taken for the allowed one."""
    def inserted(agent):
        actor_step = agent._actor_step

        def read(batch, skip=None):
            output = actor_step(batch, skip)
            output["kl"].item()
            return output
        agent._actor_step = read

    records = reads_per_update(CUDA_CONFIGURATION["PPO"](), steps=200, inserted=inserted)
    assert [len(record.reads) for record in records] == [4, 4]  # batch_iterations per segment
    assert [record.boundary.get("ppo_count") for record in records] == [1, 1]


# ---------------------------------------------------------------------------
# The device paths give the host paths' results (bitwise, on the CPU)


def _zero_advantages(agent):
    compute_returns = agent.replay.compute_returns

    def zeroed(values, next_values):
        compute_returns(values, next_values)
        agent.replay.batch.set("advantage", torch.zeros_like(agent.replay.batch.get("advantage")))
    agent.replay.compute_returns = zeroed
    return agent


@pytest.mark.parametrize("zero", [False, True], ids=["advantages", "zero-advantages"])
@pytest.mark.parametrize("agent_class", [agents.A2C, agents.PPO])
def test_the_skip_on_device_equals_the_host_read_skip(agent_class, zero):
    """Two segments, the second with all advantages 0 in the zero case (Tonic skips its actor
    steps): the same metrics, weights, Adam states (step counts included) either way."""
    def run(on_device):
        options = {"stop_on_device": on_device} if agent_class is agents.PPO else {}
        agent = initialized(agent_class(replay=replays.Segment(size=64, batch_iterations=6),
                                        skip_on_device=on_device, **options))
        metrics = [agent.update(collected_batch(agent, seed=0), 128)]
        if zero:
            _zero_advantages(agent)
        metrics.append(agent.update(collected_batch(agent, seed=1), 256))
        return agent, metrics

    (host, host_metrics), (device, device_metrics) = run(False), run(True)
    assert_same(device_metrics, host_metrics, "metrics")
    assert_same(device.state_dict(), host.state_dict(), "agent")
    steps = {int(state["step"]) for state in host.actor_optimizer.state.values()}
    first = host_metrics[0]["actor/iterations"] if agent_class is agents.PPO else 1
    second = host_metrics[1]["actor/iterations"] if agent_class is agents.PPO else 1
    assert steps == {first if zero else first + second}  # the zero segment took no actor step
    assert host_metrics[1]["actor/loss"].abs().sum() > 0 or zero


def _quartic(loss_class, part, scale):
    """`loss_class` with `scale * |theta - theta_0|^4` added to its KL or its loss: no gradient
    or curvature at theta_0 (the same direction), but large steps are rejected (backtracking)."""
    class Backtracked(loss_class):
        def distance(self):
            flat = torch.cat([p.reshape(-1) for p in self.actor_network.parameters()])
            return scale * (flat - self.start).square().sum().square()

        def kl(self, tensordict):
            return super().kl(tensordict) + (self.distance() if part == "kl" else 0)

        def actor_loss(self, tensordict):
            output = super().actor_loss(tensordict)
            if part == "loss":
                output["loss_objective"] = output["loss_objective"] + self.distance()
            return output
    return Backtracked


@pytest.mark.parametrize("case", ["first", "backtrack-kl", "backtrack-loss", "restore", "no-gradient",
                                  "categorical", "sum"])
def test_the_line_search_on_device_equals_the_host_reads(case):
    """ConjugateGradient(on_device=True) against the host-read search on the same problem:
    the same parameters after the step and the same metrics, bitwise, in each of the search's
    outcomes (the first candidate accepted, a later one, none: theta_0 restored; g = 0)."""
    def run(on_device):
        agent, loss, batch = trpo_problem(kl_reduction="sum" if case == "sum" else "mean",
                                          action_size=3 if case == "sum" else 2)
        if case == "categorical":
            agent = agents.TRPO(replay=replays.Segment(size=64))
            agent.initialize(*_categorical_specs(), seed=0)
            batch, loss = collected_batch(agent), agent.loss
            with torch.no_grad():  # what A2C.update prepares
                loss.record_old_policy(batch)
                values, next_values = loss.values(batch), loss.values(batch.get("next"))
            agent.replay.store(batch)
            agent.replay.compute_returns(values, next_values)
            batch = agent.replay.get_full(*loss.in_keys)
        if case.startswith("backtrack"):
            loss = _quartic(losses.TRPOLoss, case.split("-")[1], 200.0)(agent.model.actor, agent.model.critic)
            loss.start = torch.cat([p.detach().reshape(-1).clone() for p in agent.model.actor.parameters()])
        if case == "restore":
            class NeverInside(losses.TRPOLoss):
                def kl(self, tensordict):
                    return super().kl(tensordict) + 1.0
            loss = NeverInside(agent.model.actor, agent.model.critic)
        if case == "no-gradient":
            batch.set("advantage", torch.zeros_like(batch.get("advantage")))
        optimizer = losses.ConjugateGradient(agent.model.actor.parameters(), on_device=on_device)
        with HostReads() as reads:
            result = optimizer.step(loss, batch)
        return result, [p.detach().clone() for p in agent.model.actor.parameters()], reads.reads

    (host, host_parameters, host_reads), (device, device_parameters, device_reads) = run(False), run(True)
    assert host_reads and not device_reads
    assert_same(dict(device.items()), dict(host.items()), "metrics")
    assert_same(device_parameters, host_parameters, "parameters")
    steps = int(host.get("backtrack_steps"))
    assert steps == {"restore": 11, "no-gradient": 0, "backtrack-kl": 6, "backtrack-loss": 4}.get(case, 1)


def _categorical_specs(workers=2):
    from torchrl.data import Categorical, Composite, Unbounded
    observation = Composite(observation=Unbounded((workers, 3)), shape=(workers,))
    return observation, Categorical(3, shape=(workers,))


@pytest.mark.parametrize("agent", [
    "A2C(replay=tonic_trl.replays.Segment(size=500), skip_on_device={option})",
    "TRPO(replay=tonic_trl.replays.Segment(size=500), actor_optimizer=lambda p: "
    "tonic_trl.losses.ConjugateGradient(p, on_device={option}))"], ids=["A2C", "TRPO"])
def test_the_device_paths_give_the_same_log(in_tmp_path, agent):
    """(PPO's: test_on_policy.py's test_ppo_stop_on_device_gives_the_same_log.)"""
    argv = ["--environment", PENDULUM, "--seed", "1", "--trainer",
            "tonic_trl.Trainer(steps=1000, epoch_steps=500, save_steps=1000, test_episodes=1, show_progress=False)"]
    logs = []
    for option in ("False", "True"):
        assert main(["--agent", "tonic_trl.agents." + agent.format(option=option), "--name", option, *argv]) == 0
        logs.append(read_log(os.path.join("Pendulum-v1", option, "1")))
    assert without_time(logs[1]) == without_time(logs[0])


# ---------------------------------------------------------------------------
# Which path each agent takes by default


def test_on_device_defaults_to_cuda_with_fused_optimizers():
    parameter = torch.nn.Parameter(torch.zeros(2))
    fused, plain = optimizers.Adam([parameter]), torch.optim.Adam([parameter])
    cuda = torch.device("cuda", 0)  # a stand-in: no tensor is created on it
    assert devices.on_device(None, cuda) and devices.on_device(None, "cuda", fused)
    assert not devices.on_device(None, cuda, plain)  # its steps cannot be skipped on the device
    assert not devices.on_device(None, "cpu") and not devices.on_device(None, torch.device("cpu"), fused)
    assert devices.on_device(True, "cpu", plain) and not devices.on_device(False, cuda, fused)  # explicit wins


def test_the_agents_take_their_device_paths_on_cuda_by_default(monkeypatch):
    """With the defaults (None), an agent whose device is CUDA (a stand-in: the tensors stay on
    the CPU) takes the device paths, and an explicit False keeps the host reads."""
    taken = []
    monkeypatch.setattr(agents.PPO, "_update_with_stop_on_device", lambda self: taken.append("stop") or {})
    advantage = torch.ones(3)
    for options, expected in (({}, True), ({"stop_on_device": False, "skip_on_device": False}, False)):
        taken.clear()
        agent = initialized(agents.PPO(replay=replays.Segment(size=64), **options))
        agent.device = torch.device("cuda", 0)
        skip = agent._zero_advantage_skip(advantage)
        assert (isinstance(skip, torch.Tensor) and skip.item() == 0) if expected else skip is False
        if expected:
            agent._update_actor_critic()
            assert taken == ["stop"]
    calls = []
    original = devices.on_device
    monkeypatch.setattr(devices, "on_device", lambda *arguments: calls.append(arguments) or original(*arguments))
    agent, loss, batch = trpo_problem()
    losses.ConjugateGradient(agent.model.actor.parameters()).step(loss, batch)
    assert calls == [(None, torch.device("cpu"))]  # TRPO decides from its parameters' device


@pytest.mark.parametrize("zeros", [False, True], ids=["positive", "zero-probabilities"])
def test_the_categorical_kl_is_torchs_without_its_mask_assignments(zeros):
    """TRPOLoss's categorical KL against torch.distributions.kl_divergence: the same values,
    gradients and Fisher-vector products (double back-prop), bitwise (NaN where torch's has
    NaN), also with zero probabilities (0 in the policy: 0; 0 in the old one only: inf)."""
    from tonic_trl.losses.trpo import categorical_kl
    generator = torch.Generator().manual_seed(0)
    logits = torch.randn(64, 5, generator=generator)
    old_logits = logits + 0.1 * torch.randn(64, 5, generator=generator)
    if zeros:
        logits[0, 1] = old_logits[0, 1] = logits[1, 2] = -torch.inf
        old_logits[2, 3] = -torch.inf
    vector = torch.randn(64, 5, generator=generator)
    results = []
    for kl in (categorical_kl, torch.distributions.kl_divergence):
        parameter = logits.clone().requires_grad_()
        value = kl(torch.distributions.Categorical(logits=parameter, validate_args=False),
                   torch.distributions.Categorical(logits=old_logits, validate_args=False))
        gradient, = torch.autograd.grad(value[torch.isfinite(value)].mean(), parameter, create_graph=True)
        product, = torch.autograd.grad(torch.nan_to_num(gradient * vector).sum(), parameter)
        results.append((value.detach(), gradient.detach(), product))
    for ours, torchs in zip(*results):
        torch.testing.assert_close(ours, torchs, rtol=0, atol=0, equal_nan=True)
    assert torch.isinf(results[1][0][2]) == zeros and results[1][0].isfinite().sum() == 64 - zeros
    with HostReads() as reads:
        categorical_kl(torch.distributions.Categorical(logits=logits, validate_args=False),
                       torch.distributions.Categorical(logits=old_logits, validate_args=False))
    assert not reads.reads
