"""Discrete actions and Q-learning: categorical heads, DQN's and DecQN's targets, DecQN's
decoupled values and discretization, epsilon annealing, refusals, and short CLI runs.
Every expected value is computed here independently (by hand, or with torch.distributions)."""

import itertools
import math
import os

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Categorical
from torchrl.modules import ValueOperator

from tonic_trl import agents, envs, explorations, losses, models, replays
from tonic_trl.train import main

from helpers import in_tmp_path, one_thread, read_log  # noqa: F401 (fixtures)


def tiny_network(observation_size, shape, seed=0):
    torch.manual_seed(seed)
    return models.Network(models.ObservationEncoder(None), models.MLP(observation_size, (8,), torch.nn.ReLU),
                          models.QValueHead(8, shape))


# Discrete specs through the env stack.
@pytest.mark.parametrize("name, count", [("CartPole-v1", 2), ("Acrobot-v1", 3), ("LunarLander-v3", 4)])
def test_discrete_gym_envs_have_a_categorical_spec_and_no_rescale(name, count):
    env = envs.Gym(name)
    try:
        assert isinstance(env.action_spec, Categorical) and env.action_spec.space.n == count
        assert env.action_spec.shape == torch.Size([]) and env.action_spec.dtype == torch.int64
        assert not any(isinstance(t, envs.ActionRescale) for t in env.transform)
        env.set_seed(0)
        rollout = env.rollout(20)
        assert rollout.get("action").dtype == torch.int64
        assert set(rollout.get("action").tolist()) <= set(range(count))
    finally:
        env.close()


def test_wrap_keeps_a_categorical_spec_and_refuses_one_hot():
    from torchrl.envs import GymEnv
    env = envs.wrap(GymEnv("CartPole-v1", categorical_action_encoding=True))
    assert isinstance(env.action_spec, Categorical)
    assert not any(isinstance(t, envs.ActionRescale) for t in env.transform)
    env.close()
    with pytest.raises(ValueError, match="one-hot action specs are not supported"):
        envs.wrap(GymEnv("CartPole-v1"))


# Categorical heads of the on-policy agents.
def value_critic():
    """A stock critic for the on-policy losses (their actor losses do not read it)."""
    return ValueOperator(torch.nn.Linear(4, 1), in_keys=["observation"])


def categorical_batch(count=3, size=64, seed=0):
    generator = torch.Generator().manual_seed(seed)
    return TensorDict({"observation": torch.randn(size, 4, generator=generator),
                       "action": torch.randint(count, (size,), generator=generator),
                       "advantage": torch.randn(size, 1, generator=generator),
                       "action_log_prob": -torch.rand(size, generator=generator)}, batch_size=[size])


def test_ppo_default_model_picks_a_categorical_head_on_a_discrete_spec():
    agent = agents.PPO()
    agent.initialize(envs.Gym("CartPole-v1").observation_spec, Categorical(2), seed=0)
    assert isinstance(agent.model.actor, models.CategoricalActor)
    assert agent.model.actor.network.head.linear.out_features == 2


def test_categorical_log_probs_and_entropy_match_torch_categorical():
    network = models.Network(models.ObservationEncoder(None), models.MLP(4, (16,), torch.nn.Tanh),
                             models.CategoricalPolicyHead(16, 3))
    actor = models.CategoricalActor(network)
    batch = categorical_batch()
    logits = network(batch.get("observation"))
    reference = torch.distributions.Categorical(logits=logits)
    policy = actor.get_dist(batch)
    log_prob = losses.reading.log_prob(policy, batch.get("action"))
    assert log_prob.shape == (64,)
    torch.testing.assert_close(log_prob, reference.log_prob(batch.get("action")))
    by_hand = torch.log_softmax(logits, -1).gather(-1, batch.get("action")[:, None])[:, 0]
    torch.testing.assert_close(log_prob, by_hand)
    torch.testing.assert_close(losses.reading.entropy(policy), reference.entropy())

    # The A2C loss on it: -mean(A log pi(a|s)), its entropy and KL metrics.
    output = losses.StochasticPolicyGradientLoss(actor, value_critic()).actor_loss(batch)
    advantage = batch.get("advantage")[:, 0]
    torch.testing.assert_close(output.get("loss_objective"), -(advantage * by_hand).mean())
    probabilities = torch.softmax(logits, -1)
    torch.testing.assert_close(output.get("entropy"), -(probabilities * probabilities.log()).sum(-1).mean())
    torch.testing.assert_close(output.get("kl"), (batch.get("action_log_prob") - by_hand).mean())
    assert "std" not in output.keys()


def test_categorical_actor_samples_the_softmax_and_acts_greedily_in_tests():
    from torchrl.envs.utils import ExplorationType, set_exploration_type
    logits = torch.tensor([[2.0, 0.0, -1.0]]).log_softmax(-1)
    network = torch.nn.Module()
    network.forward = lambda observation: logits.expand(len(observation), 3)
    actor = models.CategoricalActor(network).acting(0)
    batch = TensorDict({"observation": torch.zeros(20000, 4)}, batch_size=[20000])
    with set_exploration_type(ExplorationType.RANDOM):
        counts = torch.bincount(actor(batch.clone()).get("action"), minlength=3) / 20000
    torch.testing.assert_close(counts, logits.exp()[0], atol=0.015, rtol=0)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert (actor(batch.clone()).get("action") == 0).all()


def test_trpo_kl_of_categoricals_matches_a_hand_computation():
    network = models.Network(models.ObservationEncoder(None), models.MLP(4, (16,), torch.nn.Tanh),
                             models.CategoricalPolicyHead(16, 3))
    actor = models.CategoricalActor(network)
    batch = categorical_batch()
    old_logits = torch.randn(64, 3, generator=torch.Generator().manual_seed(1))
    batch.set("logits", old_logits)
    loss = losses.TRPOLoss(actor, value_critic())
    assert "logits" in loss.in_keys and "loc" not in loss.in_keys
    new = torch.softmax(network(batch.get("observation")), -1)
    old = torch.softmax(old_logits, -1)
    by_hand = (new * (new.log() - old.log())).sum(-1).mean()
    torch.testing.assert_close(loss.kl(batch), by_hand)
    torch.testing.assert_close(losses.TRPOLoss(actor, value_critic(), kl_reduction="sum").kl(batch), by_hand)


def test_losses_take_a_stock_torchrl_categorical_actor():
    from tensordict.nn import TensorDictModule
    from torchrl.modules import ProbabilisticActor
    network = torch.nn.Linear(4, 3)
    actor = ProbabilisticActor(TensorDictModule(network, in_keys=["observation"], out_keys=["logits"]),
                               in_keys=["logits"], distribution_class=torch.distributions.Categorical)
    batch = categorical_batch()
    by_hand = torch.log_softmax(network(batch.get("observation")), -1).gather(-1, batch.get("action")[:, None])[:, 0]
    output = losses.ClippedRatioLoss(actor, value_critic()).actor_loss(batch)
    ratio = torch.exp(by_hand - batch.get("action_log_prob"))
    advantage = batch.get("advantage")[:, 0]
    expected = -torch.min(advantage * ratio, advantage * ratio.clamp(0.8, 1.2)).mean()
    torch.testing.assert_close(output.get("loss_objective"), expected)
    trpo = losses.TRPOLoss(actor, value_critic())
    assert "logits" in trpo.in_keys
    batch.set("logits", network(batch.get("observation")).detach())
    torch.testing.assert_close(trpo.kl(batch), torch.zeros(()))  # pi_old = pi


# DQN and DecQN.
def transitions():
    """One worker, 6 steps: a termination after step 2, a timeout after step 4 (n = 2)."""
    observation = torch.arange(7, dtype=torch.float32)[:, None].repeat(1, 3) / 7
    terminated = torch.tensor([0, 0, 1, 0, 0, 0], dtype=torch.bool)
    truncated = torch.tensor([0, 0, 0, 0, 1, 0], dtype=torch.bool)
    following = observation[1:].clone()
    following[2] = 5.0  # the terminal observation (the next root is a reset one)
    following[4] = -3.0  # the final observation at the timeout
    rewards = torch.tensor([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    return observation[:6], following, rewards, terminated, truncated


def stored(actions, return_steps=2, gamma=0.9):
    observation, following, rewards, terminated, truncated = transitions()
    batch = TensorDict({"observation": observation, "action": actions, "next": {
        "observation": following, "reward": rewards[:, None], "terminated": terminated[:, None],
        "truncated": truncated[:, None], "done": (terminated | truncated)[:, None]}}, batch_size=[6])
    replay = replays.Buffer(size=100, return_steps=return_steps, discount_factor=gamma)
    replay.initialize(0)
    replay.extend(batch[None])
    return replay.replay_buffer[:6]


def n_step_targets(q, target_q, return_steps=2, gamma=0.9):
    """y_t by hand: sum of the rewards up to n steps or the episode's end, then
    gamma^k Q'(s_{t+k}, argmax Q(s_{t+k})) unless the episode terminated."""
    observation, following, rewards, terminated, truncated = transitions()
    targets = []
    for t in range(6):
        total, k = 0.0, 0
        while True:
            total += gamma ** k * float(rewards[t + k])
            k += 1
            if terminated[t + k - 1] or truncated[t + k - 1] or k == return_steps or t + k == 6:
                break
        last = following[t + k - 1]
        bootstrap = 0.0 if terminated[t + k - 1] else gamma ** k * target_q(last, q(last))
        targets.append(total + bootstrap)
    return torch.tensor(targets)


def perturb(network):
    with torch.no_grad():
        for parameter in network.parameters():
            parameter.add_(torch.randn_like(parameter) * 0.5)


def test_dqn_double_q_n_step_target_across_a_termination_and_a_timeout():
    network = tiny_network(3, (4,))
    critic = ValueOperator(network, in_keys=["observation"], out_keys=["action_value"])
    loss = losses.DQNLoss(models.GreedyActor(network), critic, gamma=0.9)
    perturb(network)  # the online network now differs from the target copy
    target_network = loss.target_qvalue_network[0].module
    actions = torch.tensor([0, 1, 2, 3, 0, 1])
    batch = stored(actions)

    def q(observation):
        return int(network(observation[None])[0].argmax())

    def target_q(observation, action):
        return float(target_network(observation[None])[0, action])

    expected = n_step_targets(q, target_q)
    torch.testing.assert_close(loss.target_values(batch), expected)
    # A 1-step look at the stored discounts: zero after the termination, gamma^k otherwise.
    torch.testing.assert_close(batch.get(("next", "discount"))[:, 0], torch.tensor([0.81, 0, 0, 0.81, 0.9, 0.9]))
    output = loss(batch)
    values = network(batch.get("observation")).gather(-1, actions[:, None])[:, 0]
    errors = values - expected
    huber = torch.where(errors.abs() < 1, 0.5 * errors ** 2, errors.abs() - 0.5).mean()
    torch.testing.assert_close(output.get("loss_qvalue"), huber)
    # Without double Q, the target network chooses its own argmax.
    loss.double = False
    single = n_step_targets(lambda o: int(target_network(o[None])[0].argmax()), target_q)
    torch.testing.assert_close(loss.target_values(batch), single)


def test_decqn_double_q_n_step_target_and_joint_q():
    bins = 3
    network = tiny_network(3, (2, bins))
    critic = ValueOperator(network, in_keys=["observation"], out_keys=["action_value"])
    loss = losses.DecQNLoss(models.DecoupledGreedyActor(network), critic, bins=bins, gamma=0.9)
    perturb(network)
    target_network = loss.target_qvalue_network[0].module
    indices = torch.tensor([[0, 1], [2, 2], [1, 0], [0, 0], [2, 1], [1, 2]])
    batch = stored(models.bin_values(indices, bins))

    def q(observation):  # the per-dimension argmax of the online values
        return network(observation[None])[0].argmax(-1)

    def target_q(observation, chosen):  # the mean over dimensions of the chosen target values
        values = target_network(observation[None])[0]
        return float(sum(values[d, chosen[d]] for d in range(2)) / 2)

    torch.testing.assert_close(loss.target_values(batch), n_step_targets(q, target_q))
    values = network(batch.get("observation"))
    joint = torch.stack([(values[i, 0, indices[i, 0]] + values[i, 1, indices[i, 1]]) / 2 for i in range(6)])
    torch.testing.assert_close(losses.q_learning.chosen_values(loss.values(batch), loss.indices(batch.get("action"))),
                               joint)


def test_decqn_with_one_dimension_is_dqn():
    network = tiny_network(3, (1, 4))
    flat = tiny_network(3, (4,))
    flat.load_state_dict(network.state_dict())
    decqn = losses.DecQNLoss(models.DecoupledGreedyActor(network), ValueOperator(network, in_keys=["observation"],
                                                                         out_keys=["action_value"]), bins=4, gamma=0.9)
    dqn = losses.DQNLoss(models.GreedyActor(flat), ValueOperator(flat, in_keys=["observation"], out_keys=["action_value"]),
                         gamma=0.9)
    indices = torch.tensor([0, 1, 2, 3, 0, 1])
    decqn_output = decqn(stored(models.bin_values(indices[:, None], 4)))
    dqn_output = dqn(stored(indices))
    torch.testing.assert_close(decqn_output.get("loss_qvalue"), dqn_output.get("loss_qvalue"))


def test_decqn_greedy_action_is_the_per_dimension_argmax_and_the_joint_argmax():
    bins = 3
    network = tiny_network(5, (3, bins))
    actor = models.DecoupledGreedyActor(network)
    observation = torch.randn(50, 5)
    actions = actor(TensorDict({"observation": observation}, batch_size=[50])).get("action")
    values = network(observation).detach()
    assert torch.equal(actions, values.argmax(-1).float() - 1)  # bins 3: index k -> k - 1
    for i in range(50):  # brute force over all 27 joint actions of the mean of per-dimension values
        joint = max(itertools.product(range(bins), repeat=3),
                    key=lambda a: sum(float(values[i, d, a[d]]) for d in range(3)) / 3)
        assert actions[i].tolist() == [float(k - 1) for k in joint]


def test_discretized_actions_map_onto_the_bounds():
    assert models.bin_values(torch.arange(3), 3).tolist() == [-1.0, 0.0, 1.0]
    assert models.bin_values(torch.arange(5), 5).tolist() == [-1.0, -0.5, 0.0, 0.5, 1.0]
    indices = torch.arange(11)
    assert torch.equal(models.value_bins(models.bin_values(indices, 11), 11), indices)
    env = envs.Gym("Pendulum-v1")  # torque in [-2, 2]
    try:
        td = TensorDict({"action": models.bin_values(torch.arange(5), 5)[:, None]}, batch_size=[5])
        assert env.transform.inv(td).get("action")[:, 0].tolist() == [-2.0, -1.0, 0.0, 1.0, 2.0]
    finally:
        env.close()


def test_epsilon_anneals_linearly_then_stays():
    exploration = explorations.EpsilonGreedy(epsilon_start=1.0, epsilon_end=0.04, annealing_steps=8000)
    for steps, epsilon in [(0, 1.0), (2000, 0.76), (4000, 0.52), (8000, 0.04), (50000, 0.04)]:
        assert math.isclose(exploration.epsilon(steps), epsilon, abs_tol=1e-12)


def test_epsilon_greedy_explores_with_probability_epsilon():
    from torchrl.envs.utils import ExplorationType, set_exploration_type
    network = tiny_network(3, (4,))
    with torch.no_grad():
        network.head.linear.weight.zero_()
        network.head.linear.bias.copy_(torch.tensor([0.0, 0.0, 5.0, 0.0]))  # greedy: action 2
    exploration = explorations.EpsilonGreedy(1.0, 0.2, annealing_steps=1000, start_steps=100)
    exploration.initialize(models.GreedyActor(network), 1, seed=0)
    batch = TensorDict({"observation": torch.zeros(40000, 3)}, batch_size=[40000])
    with set_exploration_type(ExplorationType.RANDOM):
        warm = exploration(batch.clone()).get("action")  # steps 0 <= start_steps: uniform
        exploration.steps = 500  # epsilon 0.6
        mixed = exploration(batch.clone()).get("action")
    torch.testing.assert_close(torch.bincount(warm, minlength=4) / 40000, torch.full((4,), 0.25), atol=0.01, rtol=0)
    # P(2) = 1 - eps + eps / 4, each other action eps / 4.
    torch.testing.assert_close(torch.bincount(mixed, minlength=4) / 40000,
                               torch.tensor([0.15, 0.15, 0.55, 0.15]), atol=0.01, rtol=0)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert (exploration(batch.clone()).get("action") == 2).all()


# Refusals.
@pytest.mark.parametrize("agent", ["DDPG", "TD3", "SAC", "MPO", "D4PG", "TD4", "NormalRandom", "OrnsteinUhlenbeck"])
def test_continuous_agents_refuse_a_discrete_spec(agent):
    env = envs.Gym("CartPole-v1")
    with pytest.raises(agents.ActionSpecError, match=f"^{agent} needs continuous actions, not a Categorical"):
        getattr(agents, agent)().initialize(env.observation_spec, env.action_spec, seed=0)
    env.close()


def test_dqn_refuses_a_continuous_spec():
    env = envs.Gym("Pendulum-v1")
    with pytest.raises(agents.ActionSpecError, match="^DQN needs discrete actions"):
        agents.DQN().initialize(env.observation_spec, env.action_spec, seed=0)
    env.close()


def test_ddpg_on_cartpole_gives_one_error_line(in_tmp_path, capsys):
    code = main(["--agent", "tonic_trl.agents.DDPG()", "--environment", "tonic_trl.envs.Gym('CartPole-v1')",
                 "--trainer", "tonic_trl.Trainer(steps=100)"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert err == ["Error: --agent 'tonic_trl.agents.DDPG()': DDPG needs continuous actions, not a Categorical "
                   "action spec (for discrete actions use PPO, A2C, TRPO or DQN)"]


# Short CLI runs.
SMOKE = {
    "PPO": ("tonic_trl.agents.PPO(replay=tonic_trl.replays.Segment(size=200, batch_iterations=5))", "CartPole-v1"),
    "DQN": ("tonic_trl.agents.DQN(replay=tonic_trl.replays.Buffer(size=10000, batch_iterations=10, "
            "steps_before_batches=200, steps_between_batches=100))", "CartPole-v1"),
    "DecQN": ("tonic_trl.agents.DecQN(replay=tonic_trl.replays.Buffer(return_steps=3, batch_iterations=10, "
              "steps_before_batches=200), exploration=tonic_trl.explorations.EpsilonGreedy(0.1, 0.1, 0, 200))",
              "Pendulum-v1"),
}


LAYOUT = {"DQN": ["--parallel", "2", "--sequential", "2"]}  # discrete actions through worker processes


@pytest.mark.parametrize("agent", SMOKE)
def test_cli_smoke_run(in_tmp_path, agent):
    snippet, environment = SMOKE[agent]
    assert main(["--agent", snippet, "--environment", f"tonic_trl.envs.Gym('{environment}')", "--name", agent,
                 "--trainer", "tonic_trl.Trainer(steps=600, epoch_steps=200, test_episodes=1, show_progress=False)",
                 *LAYOUT.get(agent, [])]) == 0
    rows = read_log(os.path.join(environment, agent, "0"))
    assert [float(row["train/steps"]) for row in rows][-1] >= 600
    assert float(rows[-1]["critic/loss"]) > 0
    if agent == "DQN":  # play records the run's test episodes
        from tonic_trl.play import main as play
        assert play(["--path", os.path.join(environment, agent, "0"), "--video", "play.gif", "--episodes", "1"]) == 0
        assert os.path.getsize("play.gif") > 0
    if environment == "CartPole-v1":  # actions logged as indices, one store per env step of all workers
        workers = 4 if agent in LAYOUT else 1
        assert float(rows[-1]["train/action/size"]) == 200 / workers and float(rows[-1]["train/action/max"]) <= 1


def test_dqn_targets_update_periodically_and_with_torchrl_updaters():
    from torchrl.objectives import HardUpdate
    network = tiny_network(3, (2,))
    critic = ValueOperator(network, in_keys=["observation"], out_keys=["action_value"])
    loss = losses.DQNLoss(models.GreedyActor(network), critic, target_update_interval=3)
    target = loss.target_qvalue_network[0].module.head.linear.weight
    online = network.head.linear.weight
    perturb(network)
    for call in range(1, 7):
        loss.update_targets()
        assert torch.equal(target, online) == (call % 3 == 0)
        perturb(network)
    HardUpdate(loss, value_network_update_interval=0).step()  # TorchRL's updater finds the target
    assert torch.equal(target, online)
