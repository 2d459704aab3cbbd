"""The off-policy losses on the inputs an experienced TorchRL user gives them, with only TorchRL's
stock modules (MLP in TensorDictModule / ValueOperator / ProbabilisticActor / QValueActor):

1. any batch shape ([B], [T, B], [B, T], a SliceSampler's slices) gives the flattened batch's
   value and gradients, and per-sample outputs keep the batch shape;
2. TorchRL's MultiStep postproc is honoured (against TorchRL's own TD3Loss / SACLoss), and Tonic's
   n-step Buffer and MultiStep give the same targets (where they differ, the loss warns and
   `losses.MultiStep` gives Tonic's);
3. target smoothing and exploration clip to the action spec's bounds;
4. `in_keys` is exactly what forward reads, a missing key is named, `set_keys` accepts TorchRL's
   keys, `make_value_estimator(TD0, gamma=...)` works, DQN takes one-hot and index actions;
5. TorchRL's constructor keywords work (against TorchRL's DDPGLoss / TD3Loss / SACLoss / DQNLoss);
6. `replays.PrioritizedSampler` in a plain TorchRL replay buffer, and against TorchRL's own.
"""

import dataclasses
import re

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from tensordict.nn.distributions import NormalParamExtractor
from torch import nn
from torch.nn import functional
from torchrl import objectives as torchrl_objectives
from torchrl.data import Bounded, LazyTensorStorage, SliceSampler, TensorDictReplayBuffer
from torchrl.data.postprocs import MultiStep
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP, Actor, ProbabilisticActor, QValueActor, TanhNormal, ValueOperator
from torchrl.objectives import SoftUpdate, ValueEstimators

from tonic_trl import agents, explorations, losses, replays

OBS, ACT, K, BINS, N_ACTIONS = 3, 2, 11, 3, 4
SUPPORT = torch.linspace(-10.0, 10.0, K)
EXACT = dict(rtol=1e-6, atol=1e-6)


# Stock TorchRL models.
def actor():
    return TensorDictModule(nn.Sequential(MLP(in_features=OBS, out_features=ACT, num_cells=[16]), nn.Tanh()),
                            ["observation"], ["action"])


def critics(number, outputs=1):
    return [ValueOperator(MLP(in_features=OBS + ACT, out_features=outputs, num_cells=[16]),
                          in_keys=["observation", "action"]) for _ in range(number)]


def stochastic_actor():
    net = nn.Sequential(MLP(in_features=OBS, out_features=2 * ACT, num_cells=[16]), NormalParamExtractor())
    return ProbabilisticActor(TensorDictModule(net, ["observation"], ["loc", "scale"]), in_keys=["loc", "scale"],
                              out_keys=["action"], distribution_class=TanhNormal)


def q_actor(action_space="one_hot"):
    return QValueActor(MLP(in_features=OBS, out_features=N_ACTIONS, num_cells=[16]), in_keys=["observation"],
                       action_space=action_space)


def decoupled_q():
    net = nn.Sequential(MLP(in_features=OBS, out_features=ACT * BINS, num_cells=[16]), nn.Unflatten(-1, (ACT, BINS)))
    return ValueOperator(net, in_keys=["observation"], out_keys=["action_value"])


def seeded(make):
    def build():
        torch.manual_seed(0)
        return make()
    return build


# name -> (a fresh loss with seeded weights, the discrete action count or None)
CASES = {
    "DDPG": (seeded(lambda: losses.DDPGLoss(actor(), critics(1))), None),
    "TD3": (seeded(lambda: losses.TD3Loss(actor(), critics(2))), None),
    "D4PG": (seeded(lambda: losses.D4PGLoss(actor(), critics(1, K), support=SUPPORT)), None),
    "TD4": (seeded(lambda: losses.TD4Loss(actor(), critics(2, K), support=SUPPORT)), None),
    "SAC": (seeded(lambda: losses.SACLoss(stochastic_actor(), critics(2))), None),
    "SAC-learned-alpha": (seeded(lambda: losses.SACLoss(stochastic_actor(), critics(2), fixed_alpha=False)), None),
    "DQN": (seeded(lambda: losses.DQNLoss(q_actor())), N_ACTIONS),
    "DecQN": (seeded(lambda: losses.DecQNLoss(decoupled_q(), bins=BINS)), None),
}
TONIC_CASES = {  # the agents' own models (an Ensemble of twin critics, Tonic's squashed Gaussian)
    "TD3-tonic": (seeded(lambda: _tonic_loss(agents.td3, losses.TD3Loss)), None),
    "TD4-tonic": (seeded(lambda: _tonic_loss(agents.td4, agents.td4.default_loss)), None),
    "SAC-tonic": (seeded(lambda: _tonic_loss(agents.sac, losses.SACLoss)), None),
    "DQN-tonic": (seeded(lambda: _tonic_loss(agents.dqn, agents.DQN().default_loss, N_ACTIONS)), N_ACTIONS),
}


def _tonic_loss(agent_module, make, size=ACT):
    model = agent_module.default_model(OBS, size)
    return make(model.actor, model.critic)


def transitions(shape, discrete=None, seed=0):
    """A TorchRL replay's batch: no ("next", "discount"), terminated and done flags."""
    g = torch.Generator().manual_seed(seed)
    terminated = torch.rand(*shape, 1, generator=g) < 0.25
    action = (torch.randint(discrete, tuple(shape), generator=g) if discrete
              else torch.rand(*shape, ACT, generator=g) * 1.8 - 0.9)
    return TensorDict({
        "observation": torch.randn(*shape, OBS, generator=g), "action": action,
        "next": {"observation": torch.randn(*shape, OBS, generator=g), "reward": torch.randn(*shape, 1, generator=g),
                 "terminated": terminated, "done": terminated.clone(), "truncated": torch.zeros_like(terminated)}},
        batch_size=shape)


def run(loss, batch, seed=1):
    """forward's outputs, the gradients of the sum of its loss_* entries, and the batch's td_error."""
    torch.manual_seed(seed)
    output = loss(batch)
    total = sum(value.sum() for key, value in output.items() if key.startswith("loss_"))
    loss.zero_grad()
    total.backward()
    gradients = [None if p.grad is None else p.grad.clone() for p in loss.parameters()]
    return output, gradients, batch.get("td_error")


def assert_same_run(first, second, reshape=None):
    (output, gradients, td_error), (expected, expected_gradients, expected_td_error) = first, second
    keys = [key for key in expected.keys() if key.startswith("loss_")]
    assert keys and keys == [key for key in output.keys() if key.startswith("loss_")]
    for key in keys:
        value = output[key] if reshape is None else output[key].reshape(-1)
        torch.testing.assert_close(value, expected[key], **EXACT, msg=key)
    assert len(gradients) == len(expected_gradients) and any(g is not None for g in gradients)
    for gradient, reference in zip(gradients, expected_gradients):
        assert (gradient is None) == (reference is None)
        if gradient is not None:
            torch.testing.assert_close(gradient, reference, **EXACT)
    torch.testing.assert_close(td_error.reshape(-1), expected_td_error, **EXACT)


# 1. Batch shapes.
@pytest.mark.parametrize("layout", ["[B]", "[T, B]", "[B, T]"])
@pytest.mark.parametrize("case", [*CASES, *TONIC_CASES])
def test_every_loss_gives_the_flattened_batchs_value_and_gradients(case, layout):
    make, discrete = {**CASES, **TONIC_CASES}[case]
    collected = transitions((4, 6), discrete)  # time-major, as a collector's [T, B] after a transpose
    shaped = {"[B]": collected.reshape(-1), "[T, B]": collected,
              "[B, T]": collected.transpose(0, 1).contiguous()}[layout]
    result = run(make(), shaped.clone())
    assert result[2].shape == shaped.batch_size  # the TD errors keep the batch shape
    assert_same_run(result, run(make(), shaped.reshape(-1).clone()))


@pytest.mark.parametrize("case", ["TD3", "SAC", "DQN", "TD4"])
def test_reduction_none_keeps_the_batch_shape_and_sum_is_the_mean_times_the_samples(case):
    make, discrete = CASES[case]
    batch = transitions((4, 6), discrete)
    means = run(make(), batch.clone())[0]
    for reduction in ("none", "sum"):
        loss = make()
        loss.reduction = reduction
        output = run(loss, batch.clone())[0]
        for key in (key for key in means.keys() if key.startswith("loss_")):
            if reduction == "none":
                assert output[key].shape == batch.batch_size, key
                torch.testing.assert_close(output[key].mean(), means[key], **EXACT)
            else:
                torch.testing.assert_close(output[key], means[key] * batch.numel(), rtol=1e-6, atol=1e-5)


def test_slices_from_torchrls_slice_sampler_give_the_value_of_the_same_slices_as_rows():
    make, _ = CASES["TD3"]
    data = transitions((100,))
    data["episode"] = torch.arange(100) // 25
    replay = TensorDictReplayBuffer(storage=LazyTensorStorage(100), batch_size=24,
                                    sampler=SliceSampler(num_slices=4, traj_key="episode"))
    replay.extend(data)
    torch.manual_seed(0)
    sample = replay.sample()
    assert sample.batch_size == (24,)
    rows = sample.reshape(4, 6)
    assert (rows["episode"] == rows["episode"][:, :1]).all()  # each row one slice of one episode
    assert_same_run(run(make(), rows.clone()), run(make(), sample.clone()))


# 2. n-step: TorchRL's MultiStep and Tonic's Buffer.
GAMMA, STEPS = 0.9, 3


def episodes(workers=2, steps=20, seed=0):
    """A collector batch [W, T]: worker 0 terminates at t=5 and times out at t=12, worker 1
    terminates at t=9 and t=15; ("next", "observation") is the next step's, or an episode's
    final one."""
    g = torch.Generator().manual_seed(seed)
    terminated = torch.zeros(workers, steps, 1, dtype=torch.bool)
    truncated = torch.zeros_like(terminated)
    terminated[0, 5] = terminated[1, 9] = terminated[1, 15] = True
    truncated[0, 12] = True
    observation = torch.randn(workers, steps + 1, OBS, generator=g)
    following = observation[:, 1:].clone()
    ends = (terminated | truncated)[..., 0]
    following[ends] = torch.randn(int(ends.sum()), OBS, generator=g)  # the final observations
    return TensorDict({
        "observation": observation[:, :-1], "action": torch.rand(workers, steps, ACT, generator=g) * 2 - 1,
        "next": {"observation": following, "reward": torch.randn(workers, steps, 1, generator=g),
                 "terminated": terminated, "truncated": truncated, "done": terminated | truncated}},
        batch_size=[workers, steps])


def test_td3_on_a_multistep_batch_equals_torchrls_td3loss():
    torch.manual_seed(0)
    policy, twins = actor(), critics(2)
    theirs = torchrl_objectives.TD3Loss(policy, twins, action_spec=Bounded(-1.0, 1.0, (ACT,)), loss_function="l2")
    theirs.make_value_estimator(ValueEstimators.TD0, gamma=GAMMA)
    ours = losses.TD3Loss(policy, twins, gamma=GAMMA)
    batch = MultiStep(GAMMA, STEPS)(episodes())
    assert (batch["steps_to_next_obs"] > 1).any()
    expected = run(theirs, batch.clone())[0]
    with pytest.warns(UserWarning, match="MultiStep keeps"):
        output = run(ours, batch.clone())[0]
    for key in ("loss_qvalue", "loss_actor"):
        torch.testing.assert_close(output[key], expected[key], **EXACT, msg=key)
    one_step = run(losses.TD3Loss(policy, twins, gamma=GAMMA), batch.exclude("steps_to_next_obs"))[0]
    assert not torch.allclose(one_step["loss_qvalue"], expected["loss_qvalue"])  # gamma^k matters here


def test_sac_on_a_multistep_batch_equals_torchrls_sacloss():
    torch.manual_seed(0)
    policy, twins = stochastic_actor(), critics(2)
    theirs = torchrl_objectives.SACLoss(policy, twins, num_qvalue_nets=2, loss_function="l2", alpha_init=0.2,
                                        fixed_alpha=True, target_entropy=-float(ACT))
    theirs.make_value_estimator(ValueEstimators.TD0, gamma=GAMMA)
    ours = losses.SACLoss(policy, twins, alpha_init=0.2, fixed_alpha=True)
    ours.make_value_estimator(ValueEstimators.TD0, gamma=GAMMA)
    batch = MultiStep(GAMMA, STEPS)(episodes())
    expected = run(theirs, batch.clone())[0]
    with pytest.warns(UserWarning, match="MultiStep keeps"):
        output = run(ours, batch.clone())[0]
    for key in ("loss_qvalue", "loss_actor"):
        torch.testing.assert_close(output[key], expected[key], **EXACT, msg=key)


def test_tonics_n_step_buffer_and_multistep_give_the_same_targets_but_at_a_termination_inside_a_window():
    torch.manual_seed(0)
    loss = losses.DDPGLoss(actor(), critics(1), gamma=GAMMA)
    batch = episodes()
    buffer = replays.Buffer(size=1000, return_steps=STEPS, discount_factor=GAMMA)
    buffer.initialize(0)
    buffer.extend(batch)
    workers, steps = batch.shape
    stored = buffer.replay_buffer[:len(buffer)].reshape(steps, workers).transpose(0, 1)  # [W, T], as collected
    stock, fixed = MultiStep(GAMMA, STEPS)(batch), losses.MultiStep(GAMMA, STEPS)(batch)
    with torch.no_grad():
        tonic = loss.target_values(stored)[0]
        ours = loss.target_values(fixed)[0]
        with pytest.warns(UserWarning, match="MultiStep keeps"):
            torchrl = loss.target_values(stock)[0]
    torch.testing.assert_close(ours, tonic, **EXACT)
    torch.testing.assert_close(fixed["next", "reward"], stored["next", "reward"], **EXACT)
    torch.testing.assert_close(fixed["next", "discount"], stored["next", "discount"], **EXACT)
    assert torch.equal(fixed["next", "terminated"], stored["next", "discount"] == 0)
    # TorchRL's flag stays at the window's first step: the windows of k > 1 steps that reach a
    # termination (2 per termination with n = 3) keep terminated=False and bootstrap gamma^k Q(s_T).
    reaches = (stored["next", "discount"][..., 0] == 0) & (stock["steps_to_next_obs"] > 1)
    assert reaches.sum() == 6 and not stock["next", "terminated"][reaches].any()
    torch.testing.assert_close(torchrl[~reaches], tonic[~reaches], **EXACT)
    q_terminal = loss.values(loss.critic_outputs(stock["next"], loss.next_action(stock["next"]), target=True))[0]
    bootstrapped = stock["next", "reward"][..., 0] + GAMMA ** stock["steps_to_next_obs"] * q_terminal
    torch.testing.assert_close(torchrl[reaches], bootstrapped[reaches].detach(), **EXACT)
    assert (torchrl[reaches] - tonic[reaches]).abs().min() > 1e-3


def test_the_multistep_warning_comes_once_per_loss():
    loss = losses.DDPGLoss(actor(), critics(1))
    batch = MultiStep(GAMMA, STEPS)(episodes())
    with pytest.warns(UserWarning, match="MultiStep keeps") as caught:
        loss(batch.clone())
        loss(batch.clone())
    assert len([w for w in caught if "MultiStep keeps" in str(w.message)]) == 1


# 3. Bounds from the spec.
def wide_actor(spec=None):
    """A TorchRL Actor whose actions reach about +-6."""
    torch.manual_seed(0)
    module = nn.Linear(OBS, ACT)
    with torch.no_grad():
        module.weight.mul_(20.0)
    return Actor(module, spec=spec) if spec is not None else Actor(module)


@pytest.mark.parametrize("given", ["actor spec", "action_spec", "bounds"])
@pytest.mark.parametrize("name", ["TD3", "TD4"])
def test_target_actions_are_clipped_to_the_spec_bounds(name, given):
    spec = Bounded(-2.0, 2.0, (ACT,))
    policy = wide_actor(spec if given == "actor spec" else None)
    keywords = {"action_spec": dict(action_spec=spec), "bounds": dict(bounds=(-2.0, 2.0))}.get(given, {})
    loss = (losses.TD3Loss(policy, critics(2), policy_noise=0.0, **keywords) if name == "TD3"
            else losses.TD4Loss(policy, critics(2, K), support=SUPPORT, policy_noise=0.0, **keywords))
    following = transitions((200,))["next"]
    raw = policy(following.clone())["action"]
    clipped = loss.next_action(following)
    assert raw.abs().max() > 2 and (clipped.abs() > 1.5).any()
    torch.testing.assert_close(clipped, raw.clamp(-2, 2))
    assert clipped.max() == 2.0 and clipped.min() == -2.0
    default = losses.TD3Loss(wide_actor(), critics(2), policy_noise=0.0)  # no spec anywhere: Tonic's [-1, 1]
    assert default.next_action(following).abs().max() == 1.0


def test_per_dimension_bounds_and_a_non_bounded_spec_is_refused():
    spec = Bounded(torch.tensor([-2.0, -0.5]), torch.tensor([2.0, 0.5]), (ACT,))
    loss = losses.TD3Loss(wide_actor(spec), critics(2), policy_noise=0.0)
    clipped = loss.next_action(transitions((200,))["next"])
    torch.testing.assert_close(clipped.amax(0), torch.tensor([2.0, 0.5]))
    torch.testing.assert_close(clipped.amin(0), torch.tensor([-2.0, -0.5]))
    from torchrl.data import Unbounded
    with pytest.raises(ValueError, match="action_spec must be a Bounded spec"):
        losses.TD3Loss(actor(), critics(2), action_spec=Unbounded((ACT,)))
    with pytest.raises(ValueError, match="not both"):
        losses.TD3Loss(actor(), critics(2), action_spec=spec, bounds=(-1, 1))


@pytest.mark.parametrize("given", ["action_spec", "actor spec"])
@pytest.mark.parametrize("kind", ["normal", "ornstein-uhlenbeck"])
def test_explorations_warm_up_in_and_clip_to_the_spec_bounds(kind, given):
    spec = Bounded(-2.0, 2.0, (ACT,))
    make = explorations.NormalActionNoise if kind == "normal" else explorations.OrnsteinUhlenbeckActionNoise
    exploration = make(start_steps=10, **({"action_spec": spec} if given == "action_spec" else {}))
    exploration.initialize(wide_actor(spec if given == "actor spec" else None), ACT, seed=0)
    states = TensorDict({"observation": torch.randn(200, OBS), "step_count": torch.ones(200, 1, dtype=torch.long)},
                        [200])
    with set_exploration_type(ExplorationType.RANDOM):
        warm = exploration(states.clone())["action"]  # step 0: uniform
        exploration.steps = 100
        acted = exploration(states.clone())["action"]
    assert warm.abs().max() <= 2 and warm.abs().max() > 1.5
    assert acted.max() == 2.0 and acted.min() == -2.0 and (acted.abs() < 2).any()
    plain = make(start_steps=10)
    plain.initialize(wide_actor(), ACT, seed=0)
    with set_exploration_type(ExplorationType.RANDOM):
        assert plain(states.clone())["action"].abs().max() <= 1
        plain.steps = 100
        assert plain(states.clone())["action"].abs().max() == 1.0


# 4. Keys.
@pytest.mark.parametrize("case", CASES)
def test_a_batch_of_exactly_the_in_keys_gives_the_loss_and_each_missing_key_is_named(case):
    make, discrete = CASES[case]
    batch = transitions((16,), discrete)
    batch["unread"], batch["next", "unread"] = torch.zeros(16, 2), torch.zeros(16, 2)
    loss = make()
    assert ("next", "terminated") in loss.in_keys and ("next", "discount") not in loss.in_keys
    assert_same_run(run(make(), batch.select(*loss.in_keys)), run(make(), batch.clone()))
    for key in loss.in_keys:
        leaf = key[-1] if isinstance(key, tuple) else key
        with pytest.raises(KeyError, match=re.escape(leaf)):
            torch.manual_seed(1)
            make()(batch.select(*loss.in_keys).exclude(key))


def test_the_missing_key_error_is_one_line_naming_the_key():
    loss = CASES["TD3"][0]()
    with pytest.raises(KeyError) as error:
        loss(transitions((8,)).exclude(("next", "terminated")))
    assert error.value.args[0] == "TD3Loss reads ('next', 'terminated'), which the batch does not have"
    with pytest.raises(KeyError, match=re.escape("reads 'observation' (its in_keys)")):
        loss(transitions((8,)).exclude("observation"))


@pytest.mark.parametrize("ours, theirs", [(losses.DDPGLoss, torchrl_objectives.DDPGLoss),
                                          (losses.TD3Loss, torchrl_objectives.TD3Loss),
                                          (losses.SACLoss, torchrl_objectives.SACLoss),
                                          (losses.DQNLoss, torchrl_objectives.DQNLoss)])
def test_set_keys_accepts_every_key_of_torchrls_loss(ours, theirs):
    accepted = {field.name for field in dataclasses.fields(ours._AcceptedKeys)}
    assert {field.name for field in dataclasses.fields(theirs._AcceptedKeys)} <= accepted
    name = {losses.DDPGLoss: "DDPG", losses.TD3Loss: "TD3", losses.SACLoss: "SAC", losses.DQNLoss: "DQN"}[ours]
    make, discrete = CASES[name]
    batch = transitions((16,), discrete)
    renamed = batch.clone()
    renamed.rename_key_(("next", "terminated"), ("next", "ended"))
    renamed.rename_key_(("next", "reward"), ("next", "gain"))
    loss = make()
    loss.set_keys(done="finished", terminated="ended", reward="gain", priority="priority")
    assert ("next", "ended") in loss.in_keys and ("next", "gain") in loss.in_keys
    output = run(loss, renamed)
    assert_same_run((output[0], output[1], renamed["priority"]), run(make(), batch))


@pytest.mark.parametrize("case", ["TD3", "SAC", "DQN"])
def test_make_value_estimator_td0_sets_gamma_and_refuses_other_estimators(case):
    make, discrete = CASES[case]
    batch = transitions((16,), discrete)
    loss = make()
    assert loss.make_value_estimator(ValueEstimators.TD0, gamma=0.5) is loss and loss.gamma == 0.5
    reference = make()
    reference.gamma = 0.5
    assert_same_run(run(loss, batch.clone()), run(reference, batch.clone()))
    assert not torch.allclose(run(make(), batch.clone())[0]["loss_qvalue"], run(loss, batch.clone())[0]["loss_qvalue"])
    for value_type, hyperparameters in ((ValueEstimators.TDLambda, dict(lmbda=0.9)), (None, dict(lmbda=0.9))):
        with pytest.raises(NotImplementedError, match=r"target is TD\(0\) with a gamma") as error:
            loss.make_value_estimator(value_type, **hyperparameters)
        assert "\n" not in str(error.value)
    assert loss.value_estimator is None and loss.value_type == ValueEstimators.TD0  # TorchRL's default path


def dqn_reference(network, batch, gamma=0.99):
    """Double DQN's Huber loss by hand, its target network equal to the online one (at the start):
    y = r + gamma (1 - terminated) Q(s', argmax Q(s', .)), mean smooth_l1(Q(s, a) - y)."""
    values = network(batch["observation"])
    next_values = network(batch["next", "observation"]).detach()
    bootstrap = next_values.gather(-1, next_values.argmax(-1, keepdim=True))[:, 0]
    y = batch["next", "reward"][:, 0] + gamma * (~batch["next", "terminated"][:, 0]) * bootstrap
    errors = values.gather(-1, batch["action"][:, None])[:, 0] - y
    return functional.smooth_l1_loss(errors, torch.zeros_like(errors))


def test_dqn_takes_one_hot_and_index_actions():
    make, _ = CASES["DQN"]
    batch = transitions((16,), N_ACTIONS)
    index = batch["action"]
    loss = make()
    expected = dqn_reference(loss.qvalue_network[0].module[0].module, batch)  # QValueActor's MLP
    for actions in (index, index[:, None], functional.one_hot(index, N_ACTIONS)):
        output = make()(batch.clone().set("action", actions))
        torch.testing.assert_close(output["loss_qvalue"], expected, **EXACT)
    torch.manual_seed(0)
    by_keyword = losses.DQNLoss(value_network=q_actor())  # TorchRL's keyword for its one network
    torch.testing.assert_close(by_keyword(batch.clone())["loss_qvalue"], expected, **EXACT)


# 5. TorchRL's constructor keywords, against TorchRL's own losses.
def torchrl_batch(size=32, seed=0):
    return transitions((size,), seed=seed)


def _same_weights():
    torch.manual_seed(0)
    return actor(), critics(1)[0]


@pytest.mark.parametrize("loss_function", ["l2", "l1", "smooth_l1"])
@pytest.mark.parametrize("delays", [(True, True), (False, True), (True, False)])
@pytest.mark.parametrize("reduction", ["mean", "sum", "none"])
def test_ddpg_with_torchrls_keywords_equals_torchrls_ddpgloss(loss_function, delays, reduction):
    policy, critic = _same_weights()
    delay_actor, delay_value = delays
    keywords = dict(loss_function=loss_function, delay_actor=delay_actor, delay_value=delay_value,
                    reduction=reduction)
    theirs = torchrl_objectives.DDPGLoss(policy, critic, **keywords)
    theirs.make_value_estimator(ValueEstimators.TD0, gamma=0.9)
    ours = losses.DDPGLoss(policy, value_network=critic, **keywords)
    ours.make_value_estimator(ValueEstimators.TD0, gamma=0.9)
    batch = torchrl_batch()
    with torch.no_grad():  # moved targets, so that a delayed network differs from its online one
        for name, target, delayed in (("target_actor_network_params", ours.target_actor_network, delay_actor),
                                      ("target_value_network_params", ours.target_qvalue_network[0], delay_value)):
            if delayed:
                for parameter in target.parameters():
                    parameter.add_(0.1 * torch.randn_like(parameter))
                getattr(theirs, name).data.copy_(TensorDict.from_module(target).data)
    expected, output = theirs(batch.clone()), ours(batch.clone())
    torch.testing.assert_close(output["loss_qvalue"], expected["loss_value"], **EXACT)
    torch.testing.assert_close(output["loss_actor"], expected["loss_actor"], **EXACT)
    assert (not delay_actor) == ("target_actor_network_params" not in dict(ours.named_children()))
    assert (not delay_value) == ("target_qvalue_network_params" not in dict(ours.named_children()))


def test_td3_with_torchrls_noise_and_bounds_keywords_equals_torchrls_td3loss():
    torch.manual_seed(0)
    policy, twins = wide_actor(), critics(2)
    spec = Bounded(-2.0, 2.0, (ACT,))
    keywords = dict(action_spec=spec, policy_noise=0.4, noise_clip=0.3, loss_function="smooth_l1", num_qvalue_nets=2)
    theirs = torchrl_objectives.TD3Loss(policy, twins, **keywords)
    theirs.make_value_estimator(ValueEstimators.TD0, gamma=0.9)
    ours = losses.TD3Loss(policy, twins, gamma=0.9, priority_key="priority", **keywords)  # (TorchRL 0.14 refuses it)
    assert (ours.target_action_noise, ours.target_action_noise_clip) == (0.4, 0.3)
    batch = torchrl_batch()
    batch["action"] = batch["action"] * 2
    expected = run(theirs, batch.clone(), seed=3)[0]
    ours_batch = batch.clone()
    output = run(ours, ours_batch, seed=3)[0]
    for key in ("loss_qvalue", "loss_actor"):
        torch.testing.assert_close(output[key], expected[key], **EXACT, msg=key)
    assert "priority" in ours_batch.keys() and "td_error" not in ours_batch.keys()
    with pytest.raises(ValueError, match="name one hyperparameter"):
        losses.TD3Loss(policy, twins, target_action_noise=0.3, policy_noise=0.4)
    with pytest.raises(ValueError, match="loss_function must be one of"):
        losses.TD3Loss(policy, twins, loss_function="huber")


def test_sac_with_torchrls_learned_alpha_keywords_equals_torchrls_sacloss():
    torch.manual_seed(0)
    policy, twins = stochastic_actor(), critics(2)
    keywords = dict(num_qvalue_nets=2, loss_function="l2", alpha_init=0.5, fixed_alpha=False, min_alpha=0.1,
                    max_alpha=2.0, action_spec=Bounded(-1.0, 1.0, (ACT,)))
    theirs = torchrl_objectives.SACLoss(policy, twins, **keywords)
    theirs.make_value_estimator(ValueEstimators.TD0, gamma=0.9)
    ours = losses.SACLoss(policy, twins, gamma=0.9, **keywords)
    assert isinstance(ours.log_alpha, nn.Parameter) and ours.target_entropy == -float(ACT)
    batch = torchrl_batch()
    expected, output = run(theirs, batch.clone())[0], run(ours, batch.clone())[0]
    for key in ("loss_qvalue", "loss_actor", "loss_alpha", "alpha"):
        torch.testing.assert_close(output[key], expected[key], **EXACT, msg=key)
    with torch.no_grad():
        ours.log_alpha.fill_(5.0)
    assert ours.alpha.item() == pytest.approx(2.0)  # clamped to max_alpha, as TorchRL's
    with pytest.raises(ValueError, match="not both"):
        losses.SACLoss(policy, twins, alpha=0.3, alpha_init=0.5)
    fixed = losses.SACLoss(policy, twins, alpha_init=0.3, fixed_alpha=True)
    assert not isinstance(fixed.log_alpha, nn.Parameter) and fixed.alpha.item() == pytest.approx(0.3)
    assert losses.SACLoss(policy, twins).alpha.item() == pytest.approx(0.2)  # Tonic's default: fixed 0.2


@pytest.mark.parametrize("double", [True, False])
@pytest.mark.parametrize("loss_function", ["l2", "smooth_l1"])
@pytest.mark.parametrize("action_space", ["one_hot", "categorical"])
def test_dqn_with_torchrls_keywords_equals_torchrls_dqnloss(double, loss_function, action_space):
    torch.manual_seed(0)
    network = q_actor(action_space)
    theirs = torchrl_objectives.DQNLoss(network, loss_function=loss_function, double_dqn=double,
                                        action_space=action_space)
    theirs.make_value_estimator(ValueEstimators.TD0, gamma=0.9)
    ours = losses.DQNLoss(network, loss_function=loss_function, double_dqn=double, action_space=action_space,
                          gamma=0.9)
    with torch.no_grad():  # moved targets: the double choice then differs from the target's own
        for parameter in ours.target_qvalue_network.parameters():
            parameter.add_(0.3 * torch.randn_like(parameter))
        theirs.target_value_network_params.data.copy_(TensorDict.from_module(ours.target_qvalue_network[0]).data)
    batch = transitions((32,), N_ACTIONS)
    if action_space == "one_hot":
        batch["action"] = functional.one_hot(batch["action"], N_ACTIONS)
    torch.testing.assert_close(ours(batch.clone())["loss_qvalue"], theirs(batch.clone())["loss"], **EXACT)
    with pytest.raises(ValueError, match="name one option"):
        losses.DQNLoss(network, double=True, double_dqn=False)


def test_no_delayed_critic_leaves_softupdate_the_actor_target_only():
    policy, critic = _same_weights()
    loss = losses.TD3Loss(policy, [critic, critics(1)[0]], delay_qvalue=False)
    assert loss.target_qvalue_network is loss.qvalue_network
    updater = SoftUpdate(loss, tau=0.5)
    with torch.no_grad():
        for parameter in policy.parameters():
            parameter.add_(1.0)
    updater.step()
    for target, online in zip(loss.target_actor_network.parameters(), policy.parameters()):
        assert not torch.equal(target, online)
    loss(torchrl_batch())


# 6. TorchRL's PrioritizedSampler and ours.
def test_ours_in_a_plain_torchrl_replay_buffer_samples_by_the_priorities_a_loss_writes():
    replay = TensorDictReplayBuffer(storage=LazyTensorStorage(64), batch_size=16, priority_key="td_error",
                                    sampler=replays.PrioritizedSampler(64, alpha=1.0, beta=0.5, eps=1e-8))
    replay.extend(transitions((64,)))
    loss = CASES["TD3"][0]()
    sample = replay.sample()
    assert {"index", "priority_weight"} <= set(sample.keys())
    loss(sample)
    replay.update_tensordict_priority(sample)
    written = torch.zeros(64)
    written[sample["index"]] = sample["td_error"] + 1e-8
    unsampled = torch.ones(64, dtype=torch.bool)
    unsampled[sample["index"]] = False
    written[unsampled] = 1.0  # still TorchRL's default priority
    draws = replay.sample(20000)
    frequency = torch.bincount(draws["index"], minlength=64).double() / 20000
    assert (frequency - written / written.sum()).abs().max() < 0.01
    torch.testing.assert_close(draws["priority_weight"], (written[draws["index"]] / written.min()) ** -0.5,
                               rtol=1e-5, atol=1e-6)


def test_ours_samples_as_torchrls_own_where_its_extension_loads():
    stock = pytest.importorskip("torchrl.data").PrioritizedSampler
    try:
        stock(8, alpha=0.7, beta=0.4)
    except RuntimeError as error:
        assert "SumSegmentTreeFp32 is not available" in str(error)
        pytest.skip("TorchRL's PrioritizedSampler needs its C++ extension, which does not load with this torch")
    draws = []
    for sampler in (stock(64, alpha=0.7, beta=0.4), replays.PrioritizedSampler(64, alpha=0.7, beta=0.4)):
        replay = TensorDictReplayBuffer(storage=LazyTensorStorage(64), sampler=sampler, batch_size=32,
                                        priority_key="td_error")
        replay.extend(transitions((64,)))
        replay.update_priority(torch.arange(64), torch.rand(64, generator=torch.Generator().manual_seed(0)))
        torch.manual_seed(2)
        draws.append(replay.sample())
    assert torch.equal(draws[0]["index"], draws[1]["index"])
    torch.testing.assert_close(draws[0]["priority_weight"], draws[1]["priority_weight"])
