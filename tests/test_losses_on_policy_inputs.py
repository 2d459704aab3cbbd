"""The on-policy losses (A2C's, PPO's, TRPO's) and MPO's on what a TorchRL user gives them
(issue 28): actors built from TorchRL's stock modules (torch's Normal, IndependentNormal,
TanhNormal, Categorical, OneHotCategorical) with the log-probs their forward writes, as a
collector calls it; batches of any batch shape; TorchRL's keys, keywords and value estimators;
MPO's action size. Every expected value is computed here from the networks' outputs with
torch.distributions, or by TorchRL's own losses and estimators."""

import copy

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from tensordict.nn.distributions import NormalParamExtractor
from torch import nn
from torch.nn import functional
from torchrl.data import Bounded, Categorical as CategoricalSpec, Composite, OneHot
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP, IndependentNormal, OneHotCategorical, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import A2CLoss, ClipPPOLoss, ValueEstimators
from torchrl.objectives.value import GAE

from tonic_trl import agents, losses

OBS, B = 4, 24
CONTINUOUS = {"Normal": torch.distributions.Normal, "IndependentNormal": IndependentNormal, "TanhNormal": TanhNormal}
DISCRETE = {"Categorical": torch.distributions.Categorical, "OneHotCategorical": OneHotCategorical}
LOSSES = {"A2C": losses.StochasticPolicyGradientLoss, "PPO": losses.ClippedRatioLoss, "TRPO": losses.TRPOLoss}


# ---------------------------------------------------------------------------
# Models and batches


class Model:
    """A loss's actor and critic, with the plain functions under them: `head(observation)` gives
    (loc, scale) or the logits, `value(observation)` V(s)."""

    def __init__(self, kind, actor, critic, head, value):
        self.kind, self.actor, self.critic, self.head, self.value = kind, actor, critic, head, value


def stock_model(kind, size, observation_size=OBS, seed=0, spec=None):
    """A ProbabilisticActor over `kind` (`size` action dims, or actions) and a ValueOperator,
    from TorchRL's stock modules only; the actor writes its log-prob, as in a collector."""
    torch.manual_seed(seed)
    if kind in DISCRETE:
        head = MLP(in_features=observation_size, out_features=size, num_cells=[16])
        module = TensorDictModule(head, ["observation"], ["logits"])
        spec = CategoricalSpec(size) if kind == "Categorical" else OneHot(size)
        actor = ProbabilisticActor(module, ["logits"], spec=spec, distribution_class=DISCRETE[kind],
                                   return_log_prob=True)
    else:
        head = nn.Sequential(MLP(in_features=observation_size, out_features=2 * size, num_cells=[16]),
                             NormalParamExtractor())
        module = TensorDictModule(head, ["observation"], ["loc", "scale"])
        actor = ProbabilisticActor(module, ["loc", "scale"], spec=spec, distribution_class=CONTINUOUS[kind],
                                   return_log_prob=True)
    value = MLP(in_features=observation_size, out_features=1, num_cells=[16])
    return Model(kind, actor, ValueOperator(value, in_keys=["observation"]), head, value)


def tonic_model(discrete=False, size=2):
    torch.manual_seed(0)
    model = agents.a2c.default_model(OBS, size, discrete=discrete)
    return Model("tonic-categorical" if discrete else "tonic", model.actor, model.critic, model.actor.network,
                 lambda observation: model.critic.module(observation))


def hand_log_prob(kind, head, observation, action):
    """log pi(a|s), one per sample, from the head's outputs and torch.distributions."""
    if kind in ("Categorical", "tonic-categorical"):
        return torch.distributions.Categorical(logits=head(observation)).log_prob(action)
    if kind == "OneHotCategorical":
        return (functional.log_softmax(head(observation), -1) * action).sum(-1)
    loc, scale = head(observation)
    if kind == "TanhNormal":  # a = tanh(u): log N(u) - log(1 - a^2), summed over the dims
        return (torch.distributions.Normal(loc, scale).log_prob(torch.atanh(action))
                - torch.log1p(-action.square())).sum(-1)
    return torch.distributions.Normal(loc, scale).log_prob(action).sum(-1)


def collected(model, shape=(B,), seed=1):
    """A batch as a collector gives it (the actor's own forward under RANDOM: action, its
    log-prob, the distribution's inputs), with advantages and value targets [..., 1]; a tonic
    model's log-prob (and TRPO's loc, scale or logits) are recorded by its loss."""
    generator = torch.Generator().manual_seed(seed)
    td = TensorDict(observation=torch.randn(*shape, OBS, generator=generator), batch_size=shape)
    torch.manual_seed(seed)
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        model.actor(td)
    if model.kind.startswith("tonic"):
        losses.TRPOLoss(model.actor, model.critic).record_old_policy(td)
    td["advantage"] = torch.randn(*shape, 1, generator=generator)
    td["value_target"] = torch.randn(*shape, 1, generator=generator)
    td["unread"] = torch.randn(*shape, 2, generator=generator)  # an entry no loss reads
    return td


def moved(module, seed=2, scale=0.3):
    """The weights after a few steps: pi differs from pi_old, some PPO ratios leave the clip range."""
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for parameter in module.parameters():
            parameter.add_(scale * torch.randn(parameter.shape, generator=generator))


def objective(name, log_prob, old_log_prob, advantage, clip=0.2):
    if name == "A2C":
        return -(advantage * log_prob).mean()
    ratio = (log_prob - old_log_prob).exp()
    if name == "TRPO":
        return -(ratio * advantage).mean()
    return -torch.min(ratio * advantage, ratio.clamp(1 - clip, 1 + clip) * advantage).mean()


def assert_same_outputs(output, expected, atol=1e-6):
    assert set(output.keys()) == set(expected.keys())
    for key in expected.keys():
        torch.testing.assert_close(output[key], expected[key], rtol=0, atol=atol, msg=key)


# ---------------------------------------------------------------------------
# 1. The log-prob layout a collector writes


LAYOUTS = [("Normal", 1), ("Normal", 3), ("IndependentNormal", 1), ("IndependentNormal", 3), ("TanhNormal", 1),
           ("TanhNormal", 3), ("Categorical", 3), ("OneHotCategorical", 3)]


@pytest.mark.parametrize("kind,size", LAYOUTS)
@pytest.mark.parametrize("name", list(LOSSES))
def test_objective_on_a_collectors_log_probs_equals_the_hand_computation(name, kind, size):
    """torch's Normal writes its log-prob per action dim ([B, A]); the loss sums it over the dims
    as it sums the policy's, for A = 1 (no broadcast to [B, B]) and A = 3 (no crash)."""
    model = stock_model(kind, size)
    td = collected(model)
    assert td["action_log_prob"].shape == ((B, size) if kind == "Normal" else (B,))
    old_head = copy.deepcopy(model.head)
    moved(model.head)
    with torch.no_grad():
        old = hand_log_prob(kind, old_head, td["observation"], td["action"])
        new = hand_log_prob(kind, model.head, td["observation"], td["action"])
    tolerance = dict(rtol=1e-4, atol=1e-5) if kind == "TanhNormal" else dict(rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(td["action_log_prob"].reshape(B, -1).sum(-1), old, **tolerance)  # the collector's
    output = LOSSES[name](model.actor, model.critic)(td)
    advantage = td["advantage"][:, 0]
    torch.testing.assert_close(output["loss_objective"], objective(name, new, old, advantage), **tolerance)
    if name != "TRPO":
        torch.testing.assert_close(output["kl"], (old - new).mean(), **tolerance)
    if name == "PPO":
        ratio = (new - old).exp()
        assert 0 < output["clip_fraction"] == ((ratio - 1).abs() > 0.2).float().mean()


def test_a_collectors_batch_from_a_gym_env():
    """A torchrl Collector over GymEnv('Pendulum-v1') with a torch Normal actor (A = 1): the
    collected [T, 1] log-probs give PPO's objective by hand."""
    from torchrl.collectors import Collector
    from torchrl.envs import GymEnv

    env = GymEnv("Pendulum-v1")
    env.set_seed(0)
    model = stock_model("Normal", 1, observation_size=3, spec=env.action_spec)
    collector = Collector(env, model.actor, frames_per_batch=32, total_frames=32)
    td = next(iter(collector)).reshape(-1)
    collector.shutdown()
    assert td["action_log_prob"].shape == (32, 1)
    with torch.no_grad():
        old = hand_log_prob("Normal", model.head, td["observation"], td["action"])
    td["advantage"], td["value_target"] = torch.randn(32, 1), torch.randn(32, 1)
    moved(model.head)
    with torch.no_grad():
        new = hand_log_prob("Normal", model.head, td["observation"], td["action"])
    output = losses.ClippedRatioLoss(model.actor, model.critic)(td)
    torch.testing.assert_close(output["loss_objective"], objective("PPO", new, old, td["advantage"][:, 0]))


def test_a_log_prob_of_another_shape_is_refused_in_one_line():
    model = stock_model("IndependentNormal", 2)
    td = collected(model)
    td["action_log_prob"] = torch.zeros(B, 5, 2)
    with pytest.raises(ValueError, match=r"'action_log_prob' has shape \(24, 5, 2\): expected \(24,\)"):
        losses.ClippedRatioLoss(model.actor, model.critic)(td)


# ---------------------------------------------------------------------------
# 2. Any batch shape gives the flattened batch's values and gradients


MODELS = {
    "Normal-3": lambda: stock_model("Normal", 3), "IndependentNormal-2": lambda: stock_model("IndependentNormal", 2),
    "TanhNormal-2": lambda: stock_model("TanhNormal", 2), "Categorical": lambda: stock_model("Categorical", 3),
    "OneHotCategorical": lambda: stock_model("OneHotCategorical", 3), "tonic": tonic_model,
    "tonic-categorical": lambda: tonic_model(discrete=True, size=3)}


def shaped(td, shape):
    """`td` [24] as a [T, B] = [4, 6] batch, or as [B, T] = [6, 4] (transposed: not contiguous)."""
    if shape == "[B]":
        return td
    td = td.reshape(4, 6)
    return td if shape == "[T, B]" else td.transpose(0, 1)


def outputs_and_gradients(loss, td, parameters):
    output = loss(td)
    total = sum(value for key, value in output.items() if key.startswith("loss_"))
    gradients = torch.autograd.grad(total, parameters, allow_unused=True)
    return output.detach(), gradients


def assert_same_gradients(gradients, expected, atol=1e-6):
    for gradient, reference in zip(gradients, expected):
        assert (gradient is None) == (reference is None)
        if gradient is not None:
            torch.testing.assert_close(gradient, reference, rtol=0, atol=atol)


@pytest.mark.parametrize("shape", ["[T, B]", "[B, T]"])
@pytest.mark.parametrize("model_name", list(MODELS))
@pytest.mark.parametrize("name", list(LOSSES))
def test_on_policy_losses_give_the_flattened_batchs_values_and_gradients(name, model_name, shape):
    model = MODELS[model_name]()
    td = shaped(collected(model), shape)
    moved(model.actor)
    loss = LOSSES[name](model.actor, model.critic)
    parameters = [*model.actor.parameters(), *model.critic.parameters()]
    output, gradients = outputs_and_gradients(loss, td, parameters)
    flat_output, flat_gradients = outputs_and_gradients(loss, td.reshape(-1), parameters)
    assert_same_outputs(output, flat_output)
    assert_same_gradients(gradients, flat_gradients)
    assert all(value.shape == () for value in output.values())


@pytest.mark.parametrize("shape", ["[T, B]", "[B, T]"])
@pytest.mark.parametrize("model_name", ["tonic", "IndependentNormal-2", "Categorical"])
def test_trpo_step_gives_the_flattened_batchs_step(model_name, shape):
    """The conjugate-gradient step (its Fisher-vector products and line search) on a [T, B]
    batch: the same metrics and the same new weights as on the flattened batch."""
    model = MODELS[model_name]()
    td = shaped(collected(model), shape)
    moved(model.actor, scale=0.05)
    results = []
    for batch in (td, td.reshape(-1)):
        actor = copy.deepcopy(model.actor)
        loss = losses.TRPOLoss(actor, model.critic)
        metrics = losses.ConjugateGradient(actor.parameters()).step(loss, batch)
        results.append((metrics, [parameter.detach().clone() for parameter in actor.parameters()]))
    (metrics, weights), (flat_metrics, flat_weights) = results
    assert_same_outputs(metrics, flat_metrics)
    assert flat_metrics["backtrack_steps"] >= 1 and flat_metrics["kl"] > 0  # a step was taken
    assert_same_gradients(weights, flat_weights)


MPO_MODELS = {"tonic": lambda: agents.mpo.default_model(OBS, 2), "IndependentNormal": lambda: stock_model(
    "IndependentNormal", 2).actor, "Normal": lambda: stock_model("Normal", 2).actor}


def mpo_loss(model_name, action_size=2, **options):
    torch.manual_seed(0)
    actor = MPO_MODELS[model_name]()
    actor = actor.actor if model_name == "tonic" else actor
    critic = ValueOperator(MLP(in_features=OBS + 2, out_features=1, num_cells=[16]), in_keys=["observation", "action"])
    return losses.MPOLoss(actor, critic, action_size, **options)


def replayed(shape=(B,), seed=3):
    generator = torch.Generator().manual_seed(seed)
    terminated = torch.rand(*shape, 1, generator=generator) < 0.2
    return TensorDict({"observation": torch.randn(*shape, OBS, generator=generator),
                       "action": torch.rand(*shape, 2, generator=generator) * 2.4 - 1.2,
                       "next": {"observation": torch.randn(*shape, OBS, generator=generator),
                                "reward": torch.randn(*shape, 1, generator=generator),
                                "discount": 0.99 * (~terminated).float(), "terminated": terminated,
                                "done": terminated}}, batch_size=shape)


def mpo_outputs_and_gradients(loss, td, part):
    torch.manual_seed(4)  # the same samples: [N, T, B, A] and [N, T * B, A] are the same draws
    output = getattr(loss, part)(td)
    total = sum(value for key, value in output.items() if key.startswith("loss_"))
    parameters = [*loss.actor_network.parameters(), *loss.qvalue_network.parameters(), *loss.dual_parameters()]
    gradients = torch.autograd.grad(total, parameters, allow_unused=True)
    return TensorDict({key: value.detach() for key, value in output.items()}), gradients


@pytest.mark.parametrize("shape", ["[T, B]", "[B, T]"])
@pytest.mark.parametrize("action_size", [2, None])
@pytest.mark.parametrize("model_name", list(MPO_MODELS))
def test_mpo_actor_loss_gives_the_flattened_batchs_values_and_gradients(model_name, action_size, shape):
    loss = mpo_loss(model_name, action_size)
    moved(loss.actor_network, scale=0.05)  # the online policy away from the target's: KL terms > 0
    td = shaped(replayed(), shape)
    output, gradients = mpo_outputs_and_gradients(loss, td, "actor_loss")
    flat_output, flat_gradients = mpo_outputs_and_gradients(loss, td.reshape(-1), "actor_loss")
    assert flat_output["kl_mean_loss"] > 0
    assert_same_outputs(output, flat_output)
    assert_same_gradients(gradients, flat_gradients)


@pytest.mark.parametrize("shape", ["[T, B]", "[B, T]"])
def test_mpo_critic_loss_gives_the_flattened_batchs_values_and_gradients(shape):
    loss = mpo_loss("IndependentNormal")
    td = shaped(replayed(), shape)
    output, gradients = mpo_outputs_and_gradients(loss, td, "critic_loss")
    flat_output, flat_gradients = mpo_outputs_and_gradients(loss, td.reshape(-1), "critic_loss")
    assert_same_outputs(output, flat_output)
    assert_same_gradients(gradients, flat_gradients)


# ---------------------------------------------------------------------------
# 3. MPO's action size


@pytest.mark.parametrize("size", [1, 2])
def test_mpo_action_size_from_the_spec_the_action_spec_or_the_first_batch(size):
    """A NormalParamExtractor head has 2A outputs: the duals get A entries, from the actor's
    spec, from `action_spec` (a spec or a Composite), or else from the first batch's Gaussian;
    the losses equal those of `action_size=A`."""
    def loss_of(**options):
        model = stock_model("IndependentNormal", size, spec=options.pop("spec", None))
        critic = ValueOperator(MLP(in_features=OBS + size, out_features=1, num_cells=[16]),
                               in_keys=["observation", "action"])
        return losses.MPOLoss(model.actor, critic, **options)

    bounded = Bounded(-1.0, 1.0, (size,))
    sized = {"action_size": loss_of(action_size=size), "spec": loss_of(spec=bounded),
             "action_spec": loss_of(action_spec=bounded),
             "Composite action_spec": loss_of(action_spec=Composite(action=bounded))}
    for name, loss in sized.items():
        assert loss.log_alpha_mean.shape == loss.log_alpha_std.shape == (size,), name
    unsized = loss_of()
    assert unsized.log_alpha_mean.numel() == 0
    dual_optimizer = torch.optim.Adam(unsized.dual_parameters(), lr=0.1)  # given the duals before they are sized
    td = replayed()
    td["action"] = td["action"][..., :size]
    torch.manual_seed(5)
    output = unsized(td)
    assert unsized.log_alpha_mean.shape == unsized.log_alpha_std.shape == (size,)
    for name, loss in sized.items():
        torch.manual_seed(5)
        assert_same_outputs(output, loss(td))
    before = [dual.detach().clone() for dual in unsized.dual_parameters()]
    output["loss_actor"].backward()
    dual_optimizer.step()
    assert all(not torch.equal(a, b) for a, b in zip(before, unsized.dual_parameters()))
    fresh = loss_of()  # a state loads into a loss whose duals are not sized yet
    fresh.load_state_dict(unsized.state_dict())
    assert torch.equal(fresh.log_alpha_std, unsized.log_alpha_std)


def test_mpo_duals_of_another_size_than_the_policys_are_refused_in_one_line():
    loss = mpo_loss("IndependentNormal", action_size=3)
    with pytest.raises(ValueError, match="the policy has 2 action dims, its duals 3"):
        loss.actor_loss(replayed())


def test_mpo_agent_duals_unchanged():
    """The agent passes its action size: the duals have it from the start."""
    loss = mpo_loss("tonic", action_size=2)
    assert loss.log_alpha_mean.shape == (2,)
    assert mpo_loss("tonic", action_size=2, per_dim_constraining=False).log_alpha_mean.shape == (1,)


# ---------------------------------------------------------------------------
# 4. Keys: in_keys, missing keys, set_keys, value estimators


@pytest.mark.parametrize("model_name", ["IndependentNormal-2", "Normal-3", "Categorical", "tonic"])
@pytest.mark.parametrize("name", list(LOSSES))
def test_in_keys_are_exactly_what_forward_reads(name, model_name):
    """loss(td.select(*loss.in_keys)) is loss(td); without any one of them, a KeyError names it."""
    model = MODELS[model_name]()
    td = collected(model)
    loss = LOSSES[name](model.actor, model.critic)
    assert_same_outputs(loss(td.select(*loss.in_keys)), loss(td), atol=0)
    for key in loss.in_keys:
        with pytest.raises(KeyError, match=key if isinstance(key, str) else key[-1]):
            loss(td.select(*loss.in_keys).exclude(key))


@pytest.mark.parametrize("torchrl_loss", [A2CLoss, ClipPPOLoss])
@pytest.mark.parametrize("name", list(LOSSES))
def test_set_keys_accepts_every_key_of_torchrls_loss(name, torchrl_loss):
    model = stock_model("IndependentNormal", 2)
    loss = LOSSES[name](model.actor, model.critic)
    accepted = set(torchrl_loss._AcceptedKeys.__dataclass_fields__)
    loss.set_keys(**{key: f"my_{key}" for key in accepted})
    assert all(getattr(loss.tensor_keys, key) == f"my_{key}" for key in accepted)


def test_mpo_set_keys_accepts_every_key_of_torchrls_ddpg_loss():
    from torchrl.objectives import DDPGLoss

    loss = mpo_loss("IndependentNormal")
    loss.set_keys(**{key: f"my_{key}" for key in DDPGLoss._AcceptedKeys.__dataclass_fields__})


def test_mpo_in_keys_select_what_forward_reads():
    """A batch whose discount is gamma (1 - terminated), as a TorchRL replay's: loss(td.select(*in_keys)) is loss(td)."""
    loss = mpo_loss("IndependentNormal")
    td = replayed()
    td["unread"] = torch.zeros(B, 3)
    torch.manual_seed(7)
    expected = loss(td)
    torch.manual_seed(7)
    assert_same_outputs(loss(td.select(*loss.in_keys)), expected, atol=0)


def test_mpo_missing_keys_are_named():
    loss = mpo_loss("IndependentNormal")
    td = replayed().exclude(("next", "discount"))
    for key in loss.in_keys:
        with pytest.raises(KeyError, match=key if isinstance(key, str) else key[-1]):
            loss(td.select(*loss.in_keys).exclude(key))


def test_mpo_make_value_estimator_td0_sets_its_gamma():
    td = replayed().exclude(("next", "discount"))
    loss, expected = mpo_loss("IndependentNormal"), mpo_loss("IndependentNormal", gamma=0.9)
    assert loss.make_value_estimator(ValueEstimators.TD0, gamma=0.9) is loss
    torch.manual_seed(8)
    output = loss.critic_loss(td)
    torch.manual_seed(8)
    assert_same_outputs(output, expected.critic_loss(td))
    with pytest.raises(NotImplementedError):
        loss.make_value_estimator(ValueEstimators.GAE)


def test_the_action_and_log_prob_keys_are_read_from_the_actor_as_torchrl_does():
    model = stock_model("IndependentNormal", 2)
    actor = ProbabilisticActor(model.actor.module[0], ["loc", "scale"], out_keys=["act"],
                               distribution_class=IndependentNormal, return_log_prob=True)
    loss = losses.ClippedRatioLoss(actor, model.critic)
    assert (loss.tensor_keys.action, loss.tensor_keys.sample_log_prob) == ("act", "act_log_prob")
    td = collected(Model("IndependentNormal", actor, model.critic, model.head, model.value))
    assert {"act", "act_log_prob"} <= set(td.keys()) and {"act", "act_log_prob"} <= set(loss.in_keys)
    loss(td.select(*loss.in_keys))


def rollout(model, workers=2, steps=10, seed=6):
    """A [W, T] batch as a collector gives it, with episode ends, and no advantage yet."""
    td = collected(model, (workers, steps), seed).exclude("advantage", "value_target")
    generator = torch.Generator().manual_seed(seed)
    done = torch.rand(workers, steps, 1, generator=generator) < 0.2
    terminated = done & (torch.rand(workers, steps, 1, generator=generator) < 0.5)
    td["next"] = TensorDict({"observation": torch.randn(workers, steps, OBS, generator=generator),
                             "reward": torch.randn(workers, steps, 1, generator=generator),
                             "done": done, "terminated": terminated}, batch_size=[workers, steps])
    return td


@pytest.mark.parametrize("name", list(LOSSES))
def test_make_value_estimator_gae_gives_torchrls_gae_advantages(name):
    """With make_value_estimator(GAE, ...), forward computes the missing advantage and value
    target as TorchRL's GAE module does (the caller's batch is left as it was); in_keys then
    list what the estimator reads, and set_keys renames them for it."""
    model = stock_model("IndependentNormal", 2)
    td = rollout(model)
    loss = LOSSES[name](model.actor, model.critic)
    assert loss.make_value_estimator(ValueEstimators.GAE, gamma=0.9, lmbda=0.8) is loss
    estimated = td.clone()
    GAE(gamma=0.9, lmbda=0.8, value_network=model.critic)(estimated)
    expected = LOSSES[name](model.actor, model.critic)(estimated)
    assert_same_outputs(loss(td), expected)
    assert "advantage" not in td.keys()
    assert {("next", "reward"), ("next", "done"), ("next", "terminated")} <= set(loss.in_keys)
    assert "advantage" not in loss.in_keys
    assert_same_outputs(loss(td.select(*loss.in_keys)), expected)
    renamed = td.clone()
    renamed.rename_key_(("next", "reward"), ("next", "rew"))
    loss.set_keys(reward="rew")
    assert_same_outputs(loss(renamed), expected)


@pytest.mark.parametrize("value_type", list(A2CLoss.SUPPORTED_VALUE_ESTIMATORS))
def test_every_value_estimator_of_torchrls_a2c_loss_builds(value_type):
    if value_type == ValueEstimators.MAGAE:
        pytest.skip("multi-agent GAE needs a group key")
    model = stock_model("IndependentNormal", 2)
    loss = losses.StochasticPolicyGradientLoss(model.actor, model.critic).make_value_estimator(value_type)
    output = loss(rollout(model))
    assert all(torch.isfinite(value) for value in output.values())


# ---------------------------------------------------------------------------
# 5. TorchRL's constructor keywords


def torchrl_twin(name, model, **options):
    if name == "A2C":
        options.pop("normalize_advantage", None)
        options.pop("clip_epsilon", None)
        return A2CLoss(model.actor, model.critic, **options)
    return ClipPPOLoss(model.actor, model.critic, **options)


@pytest.mark.parametrize("options", [
    dict(), dict(loss_critic_type="smooth_l1", critic_coeff=0.5), dict(loss_critic_type="l1", reduction="sum"),
    dict(normalize_advantage=True, clip_epsilon=0.1)])
@pytest.mark.parametrize("name", ["A2C", "PPO"])
def test_torchrls_keywords_give_torchrls_losses(name, options):
    """Ours and TorchRL's A2CLoss / ClipPPOLoss with the same keywords (no entropy term, which
    differs by design, and l2 where unsaid) on the same modules and batch: the same losses."""
    model = stock_model("IndependentNormal", 2)
    td = collected(model)
    moved(model.head, scale=0.1)
    options = {"loss_critic_type": "l2", **options}
    if name == "A2C":
        options.pop("normalize_advantage", None), options.pop("clip_epsilon", None)
    ours = LOSSES[name](model.actor, model.critic, entropy_bonus=False, **options)(td)
    theirs = torchrl_twin(name, model, entropy_bonus=False, **options)(td)
    for key in ("loss_objective", "loss_critic"):
        torch.testing.assert_close(ours[key], theirs[key], msg=key)


def test_entropy_keywords():
    model = stock_model("Normal", 2)
    td = collected(model)
    plain = losses.StochasticPolicyGradientLoss(model.actor, model.critic)(td)["loss_objective"]
    without = losses.StochasticPolicyGradientLoss(model.actor, model.critic, entropy_coeff=0.5, entropy_bonus=False)
    assert without(td)["loss_objective"] == plain
    bonus = losses.StochasticPolicyGradientLoss(model.actor, model.critic, entropy_coeff=0.5)(td)["loss_objective"]
    loc, scale = model.head(td["observation"])
    torch.testing.assert_close(bonus, plain - 0.5 * torch.distributions.Normal(loc, scale).entropy().mean())
    summed = losses.StochasticPolicyGradientLoss(model.actor, model.critic, reduction="sum")(td)
    torch.testing.assert_close(summed["loss_objective"], plain * B)
    squares = (model.value(td["observation"]) - td["value_target"]).square()
    torch.testing.assert_close(summed["loss_critic"], squares.sum())


def test_existing_and_aliased_keywords():
    model = stock_model("IndependentNormal", 2)
    loss = losses.ClippedRatioLoss(model.actor, model.critic, 0.3, 0.02, 0.0)
    assert (loss.ratio_clip, loss.clip_epsilon, loss.kl_threshold) == (0.3, 0.3, 0.02)
    assert losses.ClippedRatioLoss(model.actor, model.critic, clip_epsilon=0.1).ratio_clip == 0.1
    assert losses.TRPOLoss(model.actor, model.critic, 0.0, "sum").kl_reduction == "sum"
    loss = losses.TRPOLoss(actor_network=model.actor, critic_network=model.critic, critic_coeff=2.0)
    td = collected(model)
    plain = losses.TRPOLoss(model.actor, model.critic)(td)
    torch.testing.assert_close(loss(td)["loss_critic"], 2 * plain["loss_critic"])
    assert "kl" in plain.keys()


@pytest.mark.parametrize("options,message", [
    (dict(loss_critic_type="huber"), "loss_critic_type must be one of"),
    (dict(reduction="none"), "reduction must be 'mean' or 'sum'"),
    (dict(clip_epsilon=(0.1, 0.2)), "clip_epsilon must be a number"),
    (dict(ratio_clip=0.1, clip_epsilon=0.3), "the same setting: give one")])
def test_unsupported_keywords_are_refused_in_one_line(options, message):
    model = stock_model("IndependentNormal", 2)
    with pytest.raises(ValueError, match=message) as error:
        losses.ClippedRatioLoss(model.actor, model.critic, **options)
    assert "\n" not in str(error.value)


def test_mpo_action_penalty_uses_the_specs_bounds():
    """The penalty's costs -||a - clip(a, low, high)||: actions inside [-1, 1] cost nothing under
    both boxes (same losses); actions in [-1.8, 1.8] are penalized by the default box only."""
    from torchrl.data import Bounded

    default = mpo_loss("IndependentNormal")
    bounded = mpo_loss("IndependentNormal", action_spec=Bounded(-2.0, 2.0, shape=(2,)))
    assert torch.equal(bounded.action_low, torch.full((2,), -2.0))
    assert torch.equal(bounded.action_high, torch.full((2,), 2.0))
    assert (default.action_low, default.action_high) == (-1.0, 1.0)
    generator = torch.Generator().manual_seed(5)
    values = torch.randn(6, B, generator=generator)
    loc, scale = torch.zeros(B, 2), torch.ones(B, 2)

    def losses_for(loss, actions):
        total, metrics = loss.policy_and_dual_losses(actions, values, loc, scale, loc, scale)
        return total.detach()

    inside = torch.rand(6, B, 2, generator=generator) * 2 - 1
    outside = inside * 1.8  # in [-1.8, 1.8]: penalized by [-1, 1] only
    assert torch.equal(losses_for(default, inside), losses_for(bounded, inside))
    assert not torch.allclose(losses_for(default, outside), losses_for(bounded, outside))
