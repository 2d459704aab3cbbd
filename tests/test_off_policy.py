"""Tests of the off-policy deterministic agents and their parts (the Buffer's are in
test_replay.py): explorations, the twin-critic Ensemble, the DDPG/TD3/D4PG/TD4 losses
(targets by hand, the categorical projection, TD4's lower-mean target), TD3's delay, smoke
runs through `tonic_trl.train.main`, same-seed logs, exact resume, and TD4Loss on plain
TorchRL modules without the Trainer."""

import copy
import os

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import ValueOperator
from torchrl.envs.utils import ExplorationType, set_exploration_type

from tonic_trl import checkpoint, explorations, models
from tonic_trl.agents import D4PG, DDPG, TD3, TD4
from tonic_trl.losses import D4PGLoss, DDPGLoss, TD3Loss, TD4Loss, categorical_projection
from tonic_trl.replays import Buffer
from tonic_trl.train import main

from helpers import assert_same, in_tmp_path, one_thread, read_log, without_time  # noqa: F401 (fixtures)

PENDULUM = "tonic_trl.envs.Gym('Pendulum-v1')"


def batch(observations, actions, next_observations, rewards, terminated, truncated):
    """A collector-like batch [W, T] from [W, T, ...] tensors."""
    shape = rewards.shape[:2]
    return TensorDict({
        "observation": observations, "action": actions, "step_count": torch.zeros(*shape, 1, dtype=torch.long),
        "next": {"observation": next_observations, "reward": rewards, "terminated": terminated,
                 "truncated": truncated, "done": terminated | truncated}}, batch_size=shape)


# ---------------------------------------------------------------------------
# 2. Explorations


class ConstantPolicy(nn.Module):
    def __init__(self, value):
        super().__init__()
        self.value = value

    def forward(self, observation):
        return torch.full((*observation.shape[:-1], 2), self.value)


def policy_module(value):
    return TensorDictModule(ConstantPolicy(value), in_keys=["observation"], out_keys=["action"])


def act(module, workers=2, step_count=(3, 3)):
    inputs = TensorDict({"observation": torch.zeros(workers, 3),
                         "step_count": torch.tensor(step_count).reshape(workers, 1)}, [workers])
    with set_exploration_type(ExplorationType.RANDOM):
        return module(inputs)["action"]


def test_uniform_actions_while_the_step_counter_is_at_most_start_steps():
    exploration = explorations.NormalActionNoise(scale=0.0, start_steps=3).initialize(policy_module(0.5), 2, 0)
    actions = [act(exploration) for _ in range(3)]  # counters 0, 2, 4 (two workers)
    assert not torch.equal(actions[0], actions[1]) and actions[0].abs().max() <= 1
    assert (actions[2] == 0.5).all()  # 4 > 3: the policy's action
    assert exploration.steps == 6
    with set_exploration_type(ExplorationType.DETERMINISTIC):  # tests: no noise, no counting
        clipped = explorations.NoActionNoise(start_steps=None).initialize(policy_module(3.0), 2, 0)
        assert (exploration(TensorDict({"observation": torch.zeros(3)}))["action"] == 0.5).all()
    assert (act(clipped) == 1).all() and exploration.steps == 6


def test_normal_noise_and_state():
    exploration = explorations.NormalActionNoise(scale=0.1, start_steps=None).initialize(policy_module(0.0), 2, 0)
    state = copy.deepcopy(exploration.state_dict())
    noise = torch.cat([act(exploration) for _ in range(500)])
    assert abs(noise.std().item() - 0.1) < 0.01 and abs(noise.mean().item()) < 0.01
    exploration.load_state_dict(state)
    assert torch.equal(act(exploration), noise[:2])


def test_ornstein_uhlenbeck_noise_restarts_per_worker_at_episode_start():
    exploration = explorations.OrnsteinUhlenbeckActionNoise(start_steps=None).initialize(policy_module(0.0), 2, 0)
    for _ in range(20):
        act(exploration)
    before = exploration.noise.clone()
    generator = copy.deepcopy(exploration.generator)
    after = act(exploration, step_count=(0, 7))  # worker 0 starts an episode
    draws = torch.randn(2, 2, generator=generator).clamp(-2, 2)
    step = 0.1 * 0.01 ** 0.5 * draws
    assert torch.allclose(after[0], step[0])  # from 0
    assert torch.allclose(after[1], before[1] - 0.15 * before[1] * 0.01 + step[1])
    assert torch.equal(exploration.state_dict()["_extra_state"]["noise"], after)


# ---------------------------------------------------------------------------
# 3. Ensemble and losses


def small_critic(observation_size=3, action_size=2, outputs=1, normalizer=None):
    torso = models.MLP(observation_size + action_size, (16, 16), nn.ReLU)
    head = models.ValueHead(16) if outputs == 1 else models.DistributionalValueHead(16, -10.0, 10.0, outputs)
    return models.Network(models.ObservationActionEncoder(normalizer), torso, head)


def small_actor(observation_size=3, action_size=2, normalizer=None):
    return models.Network(models.ObservationEncoder(normalizer), models.MLP(observation_size, (16,), nn.ReLU),
                          models.DeterministicPolicyHead(16, action_size))


def transitions(size=8, seed=0):
    generator = torch.Generator().manual_seed(seed)
    return TensorDict({
        "observation": torch.randn(size, 3, generator=generator),
        "action": torch.rand(size, 2, generator=generator) * 2 - 1,
        "next": {"observation": torch.randn(size, 3, generator=generator),
                 "reward": torch.randn(size, 1, generator=generator),
                 "discount": (torch.rand(size, 1, generator=generator) < 0.8) * 0.99}}, [size])


def test_ensemble_equals_its_members():
    critics = [small_critic(), small_critic()]
    ensemble = models.Ensemble(critics)
    observation, action = torch.randn(4, 5, 3), torch.randn(4, 5, 2)
    outputs = ensemble(observation, action)
    assert outputs.shape == (2, 4, 5, 1)
    for index, critic in enumerate(critics):
        assert torch.allclose(outputs[index], critic(observation, action), atol=1e-6)
    with ensemble.member(1):
        alone = ensemble(observation, action)
    assert alone.shape == (1, 4, 5, 1)
    assert torch.allclose(alone[0], outputs[1])
    with ensemble.member(0):
        ensemble(observation, action.requires_grad_()).sum().backward()
    assert all(parameter.grad is None for parameter in ensemble.parameters())  # detached weights
    assert action.grad is not None


def actor_module(network):
    return models.DeterministicActor(network)


def critic_module(network):
    return ValueOperator(network, in_keys=["observation", "action"])


def test_ddpg_and_td3_critic_targets_by_hand():
    actor, critic = small_actor(), small_critic()
    data = transitions()
    loss = DDPGLoss(actor_module(actor), critic_module(critic))
    target_critic = copy.deepcopy(critic)
    with torch.no_grad():
        for parameter in critic.parameters():
            parameter.add_(0.1)  # online and target critics now differ; the loss trains `critic` itself
    next_actions = actor(data["next", "observation"])
    next_values = target_critic(data["next", "observation"], next_actions)
    targets = data["next", "reward"] + data["next", "discount"] * next_values
    online = critic(data["observation"], data["action"])
    output = loss.critic_loss(data)
    assert torch.allclose(output["loss_qvalue"], (online - targets).square().mean())
    assert torch.allclose(output["q"], online.mean())
    actor_value = loss.actor_loss(data)["loss_actor"]
    assert torch.allclose(actor_value, -critic(data["observation"], actor(data["observation"])).mean())

    critics = [small_critic(), small_critic()]
    twin = TD3Loss(actor_module(actor), [critic_module(critic) for critic in critics], target_action_noise=0.0)
    lowest = torch.minimum(*(critic(data["next", "observation"], next_actions) for critic in critics))
    targets = data["next", "reward"] + data["next", "discount"] * lowest
    output = twin.critic_loss(data)
    expected = sum((critic(data["observation"], data["action"]) - targets).square().mean() for critic in critics)
    assert torch.allclose(output["loss_qvalue"], expected) and set(output) == {"loss_qvalue", "q1", "q2"}
    # Twin critics given as one module are copies with fresh initial weights.
    fresh = TD3Loss(actor_module(actor), critic_module(small_critic())).qvalue_network
    assert not torch.equal(fresh[0].module.torso[0].weight, fresh[1].module.torso[0].weight)


def test_target_updates_are_polyak_and_td3_target_noise_is_clipped():
    actor = small_actor()
    loss = TD3Loss(actor_module(actor), [critic_module(small_critic()), critic_module(small_critic())],
                   target_coeff=0.25, target_action_noise=10.0)
    target_before = [parameter.clone() for parameter in loss.target_actor_network.parameters()]
    with torch.no_grad():
        for parameter in actor.parameters():
            parameter.add_(1.0)
    loss.update_targets()
    for before, target, online in zip(target_before, loss.target_actor_network.parameters(), actor.parameters()):
        assert torch.allclose(target, 0.75 * before + 0.25 * online)
    next_state = transitions(1000)["next"]
    torch.manual_seed(1)
    noisy = loss.next_action(next_state)
    clean = loss.target_actor_network.module(next_state["observation"])
    torch.manual_seed(1)
    noise = (10.0 * torch.randn(clean.shape)).clamp(-0.5, 0.5)
    assert torch.equal(noisy, (clean + noise).clamp(-1, 1))  # a' = clip(mu'(s') + clip(noise), -1, 1)


def dense_projection(atoms, probabilities, support):
    """Tonic §1.6 literally: z_i gets sum_j p_j clamp(1 - |Tz_j - z_i| / spacing, 0, 1)."""
    atoms = atoms.clamp(support[0], support[-1])
    spacing = support[1] - support[0]
    weights = (1 - (atoms[:, None, :] - support[None, :, None]).abs() / spacing).clamp(0, 1)
    return (weights * probabilities[:, None, :]).sum(-1)


def test_categorical_projection_by_hand_with_clipping():
    support = torch.tensor([-2.0, -1.0, 0.0, 1.0, 2.0])
    probabilities = torch.tensor([[0.1, 0.2, 0.3, 0.25, 0.15]] * 3)
    rewards, discounts = torch.tensor([0.5, -3.0, 0.25]), torch.tensor([1.0, 0.5, 0.0])
    atoms = rewards[:, None] + discounts[:, None] * support
    projected = categorical_projection(atoms, probabilities, support)
    expected = torch.tensor([
        [0.05, 0.15, 0.25, 0.275, 0.275],  # atoms -1.5 .. 2.5: halves to neighbours; 2.5 clipped to vmax
        [1.0, 0.0, 0.0, 0.0, 0.0],  # all below vmin: everything on vmin
        [0.0, 0.0, 0.75, 0.25, 0.0]])  # a terminal (d = 0): r = 0.25 split between 0 and 1
    assert torch.allclose(projected, expected, atol=1e-6)
    # Tonic's support, random shifts: the dense formula of §1.6.
    support = torch.linspace(-150.0, 150.0, 51)
    generator = torch.Generator().manual_seed(0)
    probabilities = torch.softmax(torch.randn(64, 51, generator=generator), -1)
    atoms = 100 * torch.randn(64, 1, generator=generator) + torch.rand(64, 1, generator=generator) * support
    projected = categorical_projection(atoms, probabilities, support)
    assert torch.allclose(projected, dense_projection(atoms, probabilities, support), atol=1e-5)
    assert torch.allclose(projected.sum(-1), torch.ones(64))


class Fixed(nn.Module):
    def __init__(self, outputs):
        super().__init__()
        self.outputs = outputs

    def forward(self, *inputs):
        return self.outputs


def test_td4_target_comes_from_the_lower_mean_target_critic_per_sample():
    critics = [small_critic(outputs=5), small_critic(outputs=5)]
    loss = TD4Loss(actor_module(small_actor()), [critic_module(critic) for critic in critics],
                   support=torch.linspace(-2.0, 2.0, 5))
    low, high = torch.tensor([5.0, 1, 0, 0, 0]), torch.tensor([0.0, 0, 0, 1, 5])
    # Target critic 1 is low on sample 1 and high on sample 2, critic 2 the other way round.
    loss.__dict__["target_qvalue_network"] = nn.ModuleList(
        [critic_module(Fixed(torch.stack(outputs))) for outputs in ((low, high), (high, low))])
    data = transitions(2)
    reward, discount = torch.tensor([0.5, 0.5]), torch.tensor([0.9, 0.9])
    data["next", "reward"], data["next", "discount"] = reward[:, None], discount[:, None]
    targets = loss.target_distribution(data)
    atoms = reward[:, None] + discount[:, None] * loss.support
    low_probabilities = torch.softmax(low, -1).expand(2, 5)
    assert torch.allclose(targets, categorical_projection(atoms, low_probabilities, loss.support))
    # Both online critics are trained on that one target: the loss is the sum of their CEs.
    output = loss.critic_loss(data)
    logits = torch.stack([critic(data["observation"], data["action"]) for critic in critics])
    expected = -(targets * torch.log_softmax(logits, -1)).sum(-1).mean(-1).sum()
    assert torch.allclose(output["loss_qvalue"], expected) and set(output) == {"loss_qvalue", "q1", "q2"}


def test_d4pg_actor_maximizes_the_expected_value():
    actor, critic = small_actor(), small_critic(outputs=7)
    loss = D4PGLoss(actor_module(actor), critic_module(critic), support=torch.linspace(-3.0, 3.0, 7))
    data = transitions()
    value = loss.actor_loss(data)["loss_actor"]
    logits = critic(data["observation"], actor(data["observation"]))
    assert torch.allclose(value, -(torch.softmax(logits, -1) * loss.support).sum(-1).mean())


@pytest.mark.parametrize("broken", [False, True])
def test_lean_adam_equals_torch_adam_and_resumes(broken, monkeypatch):
    """The fast layer's lean Adam step gives torch's fused Adam's parameters bit for bit; a lean
    step given its moment estimates swapped (the mutation check) does not."""
    from tonic_trl.fast.adam import LeanAdam as Adam
    if broken:
        lean_path = Adam._lean_path

        def swapped(self, closure):
            lists = lean_path(self, closure)
            return None if lists is None else (lists[0], lists[2], lists[1], lists[3])
        monkeypatch.setattr(Adam, "_lean_path", swapped)
    generator = torch.Generator().manual_seed(0)
    parameters = [[nn.Parameter(torch.randn(4, 3, generator=generator)), nn.Parameter(torch.zeros(3))]]
    parameters.append([nn.Parameter(parameter.detach().clone()) for parameter in parameters[0]])
    reference, lean = torch.optim.Adam(parameters[0], lr=0.1, fused=True), Adam(parameters[1], lr=0.1)
    for step in range(6):
        if step == 3:  # a checkpoint round trip in the middle
            lean.load_state_dict(copy.deepcopy(lean.state_dict()))
        for group in parameters:
            for parameter in group:
                parameter.grad = torch.full_like(parameter, float(step + 1)) * parameter.detach().sign()
        reference.step()
        lean.step()
        if broken and step >= 1:  # from the second step on, the lean path (the first creates the state)
            assert not all(torch.equal(a, b) for a, b in zip(*parameters))
            return
        for a, b in zip(*parameters):
            assert torch.equal(a, b)
    assert lean._state_lists is not None  # the lean path did run


def test_lean_adam_runs_step_hooks_and_zero_grad_clears():
    from tonic_trl.fast.adam import LeanAdam as Adam
    parameter = nn.Parameter(torch.ones(3))
    lean, calls = Adam([parameter], lr=0.1), []
    for _ in range(2):  # the second step takes the lean path
        parameter.grad = torch.ones(3)
        lean.step()
    handle = lean.register_step_pre_hook(lambda *_: calls.append("pre"))
    lean.register_step_post_hook(lambda *_: calls.append("post"))
    parameter.grad = torch.ones(3)
    lean.step()
    assert calls == ["pre", "post"]
    handle.remove()
    lean.zero_grad()
    assert parameter.grad is None


# ---------------------------------------------------------------------------
# 4. Agents: TD3's delay, smoke runs, determinism, exact resume


def specs():
    from torchrl.data import Bounded, Composite, Unbounded
    observation_spec = Composite(observation=Unbounded((3,)), step_count=Unbounded((1,), dtype=torch.int64))
    return observation_spec, Bounded(-torch.ones(2), torch.ones(2), shape=(2,))


def count_calls(agent):
    counts = {"critic": 0, "actor": 0, "targets": 0}
    for name, method in (("critic", "critic_loss"), ("actor", "actor_loss"), ("targets", "update_targets")):
        original = getattr(agent.loss, method)

        def counted(*args, original=original, name=name):
            counts[name] += 1
            return original(*args)
        setattr(agent.loss, method, counted)
    return counts


@pytest.mark.parametrize("agent_class, expected", [(TD3, (50, 25, 25)), (DDPG, (50, 50, 50)),
                                                   (TD4, (50, 25, 25)), (D4PG, (50, 50, 50))])
def test_update_counts_in_one_phase(agent_class, expected):
    agent = agent_class(replay=Buffer(steps_before_batches=50, batch_size=8))
    agent.initialize(*specs(), seed=0)
    counts = count_calls(agent)
    generator = torch.Generator().manual_seed(0)
    data = batch(torch.randn(1, 50, 3, generator=generator), torch.rand(1, 50, 2, generator=generator),
                 torch.randn(1, 50, 3, generator=generator), torch.randn(1, 50, 1, generator=generator),
                 torch.zeros(1, 50, 1, dtype=torch.bool), torch.zeros(1, 50, 1, dtype=torch.bool))
    metrics = agent.update(data, 50)  # exactly one phase
    assert (counts["critic"], counts["actor"], counts["targets"]) == expected
    assert metrics["critic/loss"].shape == (expected[0],) and metrics["actor/loss"].shape == (expected[1],)
    assert agent.exploration.steps == 50
    assert agent.update(data[:, :10], 60) == {}  # not 50 steps since the last phase


def short(agent, extra=""):
    """A small replay: 5 batches of 32 per phase (the runs check what holds at any count)."""
    return (f"tonic_trl.agents.{agent}(replay=tonic_trl.replays.Buffer(size=20000, batch_size=32, batch_iterations=5, "
            f"steps_before_batches=300{extra}), exploration=tonic_trl.explorations.NormalActionNoise(start_steps=300))")


def trainer(steps, save_steps=None, epoch_steps=500):
    return (f"tonic_trl.Trainer(steps={steps}, epoch_steps={epoch_steps}, save_steps={save_steps or steps}, "
            "test_episodes=1, show_progress=False)")


@pytest.mark.parametrize("agent, flags", [("DDPG", []), ("TD3", ["--sequential", "2"]), ("D4PG", []),
                                          ("TD4", [])])
def test_smoke_runs_through_train_main(in_tmp_path, agent, flags):
    assert main(["--agent", short(agent), "--environment", PENDULUM, "--trainer", trainer(500, epoch_steps=250),
                 *flags]) == 0
    name = agent + ("-1x2" if flags else "")
    rows = read_log(os.path.join("Pendulum-v1", name, "0"))
    keys = {"actor/loss", "critic/loss", *(("critic/q1", "critic/q2") if agent in ("TD3", "TD4") else ("critic/q",))}
    assert keys <= set(rows[-1]) and all(np.isfinite(float(rows[-1][key])) for key in keys)
    # Batches of 100 steps with 2 workers: an epoch ends at 300; the final partial epoch is logged at 500.
    assert [float(row["train/steps"]) for row in rows] == ([300, 500] if flags else [250, 500])


def test_control_suite_smoke_run(in_tmp_path):
    arguments = ["--agent", short("TD4"), "--environment", "tonic_trl.envs.ControlSuite('cartpole-swingup')",
                 "--trainer", trainer(400, epoch_steps=400).replace("test_episodes=1", "test_episodes=0")]
    assert main(arguments) == 0


def test_same_seed_same_log(in_tmp_path):
    arguments = ["--agent", short("TD3", ", return_steps=3"), "--environment", PENDULUM,
                 "--trainer", trainer(800, epoch_steps=400)]
    for name in ("first", "second"):
        assert main([*arguments, "--name", name]) == 0
    first, second = (read_log(os.path.join("Pendulum-v1", name, "0")) for name in ("first", "second"))
    assert without_time(first) == without_time(second) and len(first) == 2
    assert main([*arguments, "--name", "other", "--seed", "1"]) == 0
    other = read_log(os.path.join("Pendulum-v1", "other", "1"))
    assert other[-1]["critic/loss"] != first[-1]["critic/loss"]


def test_exact_resume_td3_with_its_replay(in_tmp_path):
    agent = short("TD3", ", return_steps=3")  # the n-step tail is part of the state too
    assert main(["--agent", agent, "--environment", PENDULUM, "--trainer", trainer(1000, 500), "--name", "full"]) == 0
    assert main(["--agent", agent, "--environment", PENDULUM, "--trainer", trainer(500, 500), "--name", "part"]) == 0
    part = os.path.join("Pendulum-v1", "part", "0")
    assert main(["--path", part, "--trainer", trainer(1000, 500)]) == 0
    full = os.path.join("Pendulum-v1", "full", "0")
    assert without_time(read_log(part)) == without_time(read_log(full))
    states = [checkpoint.load(os.path.join(path, "checkpoints", "step_1000.pt")) for path in (full, part)]
    assert states[0]["agent"]["replay"]["data"] is not None  # the replay is saved by default
    assert states[0]["agent"]["replay"]["data"]["observation"].shape[:2] == (1000, 1)  # [rows, W], filled
    for key in ("agent", "rng", "env"):
        assert_same(states[0][key], states[1][key], key)


# ---------------------------------------------------------------------------
# 5. TD4Loss with plain TorchRL modules, no Trainer (the README snippet)


def test_td4_loss_with_plain_torchrl_modules():
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
    from torchrl.envs import GymEnv, StepCounter, TransformedEnv
    from torchrl.modules import MLP

    torch.manual_seed(0)
    env = TransformedEnv(GymEnv("Pendulum-v1"), StepCounter(max_steps=50))
    actor = TensorDictModule(nn.Sequential(MLP(in_features=3, out_features=1, num_cells=[64, 64],
                                               activation_class=nn.ReLU), nn.Tanh()),
                             in_keys=["observation"], out_keys=["action"])
    critic = TensorDictModule(MLP(in_features=4, out_features=51, num_cells=[64, 64], activation_class=nn.ReLU),
                              in_keys=["observation", "action"], out_keys=["state_action_value"])
    loss = TD4Loss(actor, critic)  # twin copies of the critic, freshly initialized
    replay = TensorDictReplayBuffer(storage=LazyTensorStorage(1000), batch_size=64)
    replay.extend(env.rollout(200, break_when_any_done=False))  # truncated every 50 steps
    optimizer = torch.optim.Adam(loss.parameters(), lr=1e-3)
    target = copy.deepcopy(list(loss.target_qvalue_network.parameters()))
    for _ in range(5):
        data = replay.sample()  # ("next", "terminated"): the discount is gamma * (1 - terminated)
        values = loss(data)
        total = values["loss_actor"] + values["loss_qvalue"]
        optimizer.zero_grad()
        total.backward()
        optimizer.step()
        loss.update_targets()
    assert torch.isfinite(total) and set(values.keys()) >= {"loss_actor", "loss_qvalue", "q1", "q2"}
    assert not torch.equal(target[0], next(loss.target_qvalue_network.parameters()))
    assert loss.qvalue_network[0] is critic  # trained in place, and a fresh twin next to it
    assert not torch.equal(critic.module[0].weight, loss.qvalue_network[1].module[0].weight)
    trained = [p for p in loss.parameters() if p.requires_grad]
    assert len(trained) == len(list(actor.parameters())) + len(list(loss.qvalue_network.parameters()))
    env.close()
