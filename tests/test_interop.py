"""Interop: every loss of tonic_trl.losses with a tonic_trl model and with a model built only
from TorchRL's stock modules (TensorDictModule, TensorDictSequential, ProbabilisticActor
with TanhNormal / IndependentNormal / Normal, ValueOperator, a plain list of LayerNorm
critics). Each runs one update on a hand-made TensorDict; its loss values equal a
reference written here from the same weights (the targets equal the online networks at
the start), and the parameters change. Also: set_keys renaming, SoftUpdate/HardUpdate
against update_targets, and importance weights in the critic losses."""

import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from tensordict.nn.distributions import NormalParamExtractor
from torch import nn
from torch.nn import functional
from torchrl.modules import MLP, IndependentNormal, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import HardUpdate, SoftUpdate

from tonic_trl import agents, losses, optimizers

OBS, ACT, B, K = 3, 2, 16, 11
SUPPORT = torch.linspace(-10.0, 10.0, K)
TOL = dict(rtol=1e-4, atol=1e-5)


def batch(seed=0, obs="observation", act="action", reward="reward"):
    g = torch.Generator().manual_seed(seed)
    terminated = torch.rand(B, 1, generator=g) < 0.2
    return TensorDict({
        obs: torch.randn(B, OBS, generator=g), act: torch.rand(B, ACT, generator=g) * 1.8 - 0.9,
        "next": {obs: torch.randn(B, OBS, generator=g), reward: torch.randn(B, 1, generator=g),
                 "discount": 0.99 * (~terminated).float(), "terminated": terminated},
        "advantage": torch.randn(B, 1, generator=g), "value_target": torch.randn(B, 1, generator=g),
        "noise": 0.3 * torch.randn(B, generator=g)}, batch_size=[B])


# Models: each gives the loss's modules and plain functions of tensors for the reference.
class Model:
    def __init__(self, actor, critic, mu=None, gauss=None, q=None, v=None):
        self.actor, self.critic, self.mu, self.gauss, self.q, self.v = actor, critic, mu, gauss, q, v


def tonic(agent_module, **kwargs):
    torch.manual_seed(0)
    model = agent_module.default_model(OBS, ACT, **kwargs)
    actor, critic = model.actor, model.critic
    mu = actor.module if hasattr(actor, "module") and not hasattr(actor, "network") else None
    gauss = actor.network if hasattr(actor, "network") else None
    q = (lambda o, a: critic.module(o, a)) if critic.in_keys == ["observation", "action"] else None
    v = (lambda o: critic.module(o)) if critic.in_keys == ["observation"] else None
    return Model(actor, critic, mu, gauss, q, v)


def stock_deterministic(outputs=1, critics=1, layer_norm=False, obs="observation", act="action"):
    torch.manual_seed(0)
    net = MLP(in_features=OBS, out_features=ACT, num_cells=[16], activation_class=nn.ReLU)
    actor = TensorDictSequential(TensorDictModule(net, [obs], ["hidden"]),
                                 TensorDictModule(nn.Tanh(), ["hidden"], [act]))
    if layer_norm:  # a plain list of critics with LayerNorm: not an Ensemble
        nets = [nn.Sequential(nn.Linear(OBS + ACT, 16), nn.LayerNorm(16), nn.ReLU(), nn.Linear(16, outputs))
                for _ in range(critics)]
        critic = [TensorDictSequential(TensorDictModule(lambda o, a: torch.cat([o, a], -1), [obs, act], ["oa"]),
                                       TensorDictModule(n, ["oa"], ["state_action_value"])) for n in nets]
        q = lambda o, a: torch.stack([n(torch.cat([o, a], -1)) for n in nets])  # noqa: E731
    else:
        nets = [MLP(in_features=OBS + ACT, out_features=outputs, num_cells=[16], activation_class=nn.ReLU)
                for _ in range(critics)]
        critic = [ValueOperator(n, in_keys=[obs, act]) for n in nets]
        q = lambda o, a: torch.stack([n(o, a) for n in nets])  # noqa: E731
    return Model(actor, critic, mu=lambda o: torch.tanh(net(o)), q=q)


def stock_stochastic(distribution_class, critics=1, obs="observation", act="action"):
    torch.manual_seed(0)
    net = nn.Sequential(MLP(in_features=OBS, out_features=2 * ACT, num_cells=[16], activation_class=nn.ReLU),
                        NormalParamExtractor())
    actor = ProbabilisticActor(TensorDictModule(net, [obs], ["loc", "scale"]), in_keys=["loc", "scale"],
                               out_keys=[act], distribution_class=distribution_class)
    nets = [MLP(in_features=OBS + ACT, out_features=1, num_cells=[16], activation_class=nn.ReLU) for _ in range(critics)]
    value = MLP(in_features=OBS, out_features=1, num_cells=[16], activation_class=nn.Tanh)
    return Model(actor, [ValueOperator(n, in_keys=[obs, act]) for n in nets], gauss=net,
                 q=lambda o, a: torch.stack([n(o, a) for n in nets]),
                 v=value), ValueOperator(value, in_keys=[obs])


# References, from the plain functions and the batch.
def r_d(td):
    return td["next", "reward"][:, 0], td["next", "discount"][:, 0]


def ddpg_reference(m, td):
    r, d = r_d(td)
    y = r + d * m.q(td["next", "observation"], m.mu(td["next", "observation"]))[..., 0]
    q = m.q(td["observation"], td["action"])[..., 0]
    return {"loss_qvalue": (q - y).square().mean(-1).sum(),
            "loss_actor": -m.q(td["observation"], m.mu(td["observation"]))[0, :, 0].mean()}


def smoothed(m, observation):
    noise = (torch.randn(B, ACT) * 0.2).clamp(-0.5, 0.5)
    return (m.mu(observation) + noise).clamp(-1, 1)


def td3_reference(m, td):
    r, d = r_d(td)
    y = r + d * m.q(td["next", "observation"], smoothed(m, td["next", "observation"]))[..., 0].min(0).values
    q = m.q(td["observation"], td["action"])[..., 0]
    return {"loss_qvalue": (q - y).square().mean(-1).sum(),
            "loss_actor": -m.q(td["observation"], m.mu(td["observation"]))[0, :, 0].mean()}


def projection(atoms, probabilities, support):
    """Dense C51 projection: z_i gets sum_j p_j max(0, 1 - |clip(atom_j) - z_i| / dz)."""
    dz = support[1] - support[0]
    atoms = atoms.clamp(support[0], support[-1])
    weights = (1 - (atoms[..., None, :] - support[:, None]).abs() / dz).clamp(min=0)  # [B, S, K]
    return (weights * probabilities[..., None, :]).sum(-1)


def categorical_reference(m, td, support, twin):
    r, d = r_d(td)
    next_observation = td["next", "observation"]
    next_actions = smoothed(m, next_observation) if twin else m.mu(next_observation)
    probabilities = functional.softmax(m.q(next_observation, next_actions), -1)  # [N, B, K]
    atoms = r[:, None] + d[:, None] * support
    if twin:
        lowest = (probabilities * support).sum(-1).argmin(0)
        targets = projection(atoms, probabilities[lowest, torch.arange(B)], support)[None]
    else:
        targets = torch.stack([projection(atoms, p, support) for p in probabilities])
    logits = m.q(td["observation"], td["action"])
    mean = (functional.softmax(m.q(td["observation"], m.mu(td["observation"]))[0], -1) * support).sum(-1)
    return {"loss_qvalue": -(targets * functional.log_softmax(logits, -1)).sum(-1).mean(-1).sum(),
            "loss_actor": -mean.mean()}


def squashed(loc, scale, exact):
    """(a, log pi(a)) for a = tanh(loc + scale e): Tonic's 1e-6 correction or the exact log-det."""
    noise = torch.randn(loc.shape)
    u = loc + scale * noise
    actions = torch.tanh(u)
    log_normal = -0.5 * noise.square() - scale.log() - 0.5 * math.log(2 * math.pi)
    correction = 2 * (math.log(2) - u - functional.softplus(-2 * u)) if exact else torch.log(1 - actions ** 2 + 1e-6)
    return actions, (log_normal - correction).sum(-1)


def sac_reference(m, td, exact):
    r, d = r_d(td)
    next_observation = td["next", "observation"]
    next_actions, next_log_prob = squashed(*m.gauss(next_observation), exact)
    y = r + d * (m.q(next_observation, next_actions)[..., 0].min(0).values - 0.2 * next_log_prob)
    q = m.q(td["observation"], td["action"])[..., 0]
    actions, log_prob = squashed(*m.gauss(td["observation"]), exact)
    return {"loss_qvalue": (q - y).square().mean(-1).sum(),
            "loss_actor": (0.2 * log_prob - m.q(td["observation"], actions)[..., 0].min(0).values).mean()}


def mpo_reference(m, td, samples=20):
    r, d = r_d(td)
    next_loc, next_scale = m.gauss(td["next", "observation"])
    next_actions = next_loc + next_scale * torch.randn(samples, B, ACT)
    next_observation = td["next", "observation"].expand(samples, B, OBS)
    y = r + d * m.q(next_observation, next_actions)[0, ..., 0].mean(0)
    critic = (m.q(td["observation"], td["action"])[0, :, 0] - y).square().mean()
    loc, scale = m.gauss(td["observation"])  # = the target policy's at the start
    actions = loc + scale * torch.randn(samples, B, ACT)
    values = m.q(td["observation"].expand(samples, B, OBS), actions)[0, ..., 0]
    dual = functional.softplus(torch.tensor(1.0)) + 1e-8  # every temperature and alpha_mean start there

    def e_step(q, epsilon):
        return functional.softmax(q / dual, 0), dual * (epsilon + torch.logsumexp(q / dual, 0).mean() - math.log(samples))

    weights, temperature_loss = e_step(values, 0.1)
    penalty_weights, penalty_loss = e_step(-(actions - actions.clamp(-1, 1)).norm(dim=-1), 1e-3)
    weights = weights + penalty_weights
    log_normal = (-0.5 * ((actions - loc) / scale) ** 2 - scale.log() - 0.5 * math.log(2 * math.pi)).sum(-1)
    policy_loss = -2 * (log_normal * weights).sum(0).mean()  # the fixed-mean and fixed-std terms agree here
    alpha_std = functional.softplus(torch.tensor(10.0)) + 1e-8
    actor = policy_loss + ACT * (dual * 1e-3 + alpha_std * 1e-6) + temperature_loss + penalty_loss  # KL = 0
    return {"loss_qvalue": critic, "loss_actor": actor}


def log_prob(m, td):
    loc, scale = m.gauss(td["observation"])
    return torch.distributions.Normal(loc, scale).log_prob(td["action"]).sum(-1)


def on_policy_batch(m, td):
    with torch.no_grad():
        td["action_log_prob"] = log_prob(m, td) + td["noise"]
        td["loc"], td["scale"] = (value + 0.01 for value in m.gauss(td["observation"]))
    return td


def a2c_reference(m, td):
    return {"loss_objective": -(td["advantage"][:, 0] * log_prob(m, td)).mean()}


def ppo_reference(m, td):
    ratio, advantage = (log_prob(m, td) - td["action_log_prob"]).exp(), td["advantage"][:, 0]
    return {"loss_objective": -torch.min(ratio * advantage, ratio.clamp(0.8, 1.2) * advantage).mean()}


def trpo_reference(m, td):
    ratio = (log_prob(m, td) - td["action_log_prob"]).exp()
    return {"loss_objective": -(ratio * td["advantage"][:, 0]).mean()}


# The matrix.
def cases():
    def ddpg(model):
        return losses.DDPGLoss(model.actor, model.critic), ddpg_reference

    def td3(model):
        return losses.TD3Loss(model.actor, model.critic), td3_reference

    def d4pg(model, support):
        return losses.D4PGLoss(model.actor, model.critic, support=support), \
            lambda m, td: categorical_reference(m, td, support, twin=False)

    def td4(model, support):
        return losses.TD4Loss(model.actor, model.critic, support=support), \
            lambda m, td: categorical_reference(m, td, support, twin=True)

    def sac(model, exact):
        return losses.SACLoss(model.actor, model.critic), lambda m, td: sac_reference(m, td, exact)

    def mpo(model):
        return losses.MPOLoss(model.actor, model.critic, action_size=ACT), mpo_reference

    tonic_support = torch.linspace(-150.0, 150.0, 51)
    return {
        "DDPG-tonic": lambda: (tonic(agents.ddpg), ddpg),
        "DDPG-stock": lambda: (stock_deterministic(), ddpg),
        "TD3-tonic": lambda: (tonic(agents.td3), td3),
        "TD3-stock-layernorm-list": lambda: (stock_deterministic(critics=2, layer_norm=True), td3),
        "D4PG-tonic": lambda: (tonic(agents.d4pg), lambda m: d4pg(m, tonic_support)),
        "D4PG-stock": lambda: (stock_deterministic(outputs=K), lambda m: d4pg(m, SUPPORT)),
        "TD4-tonic": lambda: (tonic(agents.td4), lambda m: td4(m, tonic_support)),
        "TD4-stock": lambda: (stock_deterministic(outputs=K, critics=2), lambda m: td4(m, SUPPORT)),
        "SAC-tonic": lambda: (tonic(agents.sac), lambda m: sac(m, exact=False)),
        "SAC-stock-TanhNormal": lambda: (stock_stochastic(TanhNormal, critics=2)[0], lambda m: sac(m, exact=True)),
        "MPO-tonic": lambda: (tonic(agents.mpo), mpo),
        "MPO-stock-IndependentNormal": lambda: (stock_stochastic(IndependentNormal)[0], mpo),
    }


def networks(loss):
    return {name: [p.detach().clone() for p in module.parameters()] for name, module in loss.named_children()
            if name in ("actor_network", "qvalue_network", "critic_network")}


def assert_changed(before, loss):
    after = networks(loss)
    for name, parameters in before.items():
        assert any(not torch.equal(a, b) for a, b in zip(parameters, after[name])), f"{name} did not change"


@pytest.mark.parametrize("case", list(cases()))
def test_off_policy_loss_equals_the_reference_and_trains(case):
    model, make = cases()[case]()
    loss, reference = make(model)
    td = batch()
    torch.manual_seed(1)
    output = loss(td.clone())
    torch.manual_seed(1)
    expected = reference(model, td)
    assert set(output.keys()) >= {"loss_qvalue", "loss_actor"}
    for key, value in expected.items():
        torch.testing.assert_close(output[key], value, **TOL, msg=f"{case} {key}")
    before = networks(loss)
    optimizers.step(output, torch.optim.Adam(loss.parameters(), lr=1e-2))
    assert_changed(before, loss)


def v_regression_reference(m, td):
    return {"loss_critic": (m.v(td["observation"]) - td["value_target"]).square().mean()}


@pytest.mark.parametrize("distribution_class", [torch.distributions.Normal, IndependentNormal, "tonic"])
@pytest.mark.parametrize("kind", ["A2C", "PPO", "TRPO"])
def test_on_policy_losses_equal_the_reference_and_train(kind, distribution_class):
    """One loss per agent: forward = the actor loss (A2C's, PPO's, TRPO's) and Tonic's V
    regression, with the actor's and the ValueOperator's weights both trained by one step."""
    if distribution_class == "tonic":
        model = tonic(agents.a2c)
        critic = model.critic
    else:
        model, critic = stock_stochastic(distribution_class)
    loss_class, reference = {"A2C": (losses.StochasticPolicyGradientLoss, a2c_reference),
                             "PPO": (losses.ClippedRatioLoss, ppo_reference),
                             "TRPO": (losses.TRPOLoss, trpo_reference)}[kind]
    loss = loss_class(model.actor, critic)
    td = on_policy_batch(model, batch())
    output = loss(td)
    expected = {**reference(model, td), **v_regression_reference(model, td)}
    assert set(output.keys()) >= set(expected) | {"v"}
    for key, value in expected.items():
        torch.testing.assert_close(output[key], value, **TOL, msg=f"{kind} {key}")
    for part in ("actor_loss", "critic_loss"):  # the pieces the agents step one by one
        for key, value in getattr(loss, part)(td).items():
            torch.testing.assert_close(value.detach(), output[key], msg=f"{part} {key}")
    if kind != "TRPO":  # the approximate KL mean(log pi_old - log pi); PPO stops above 0.015
        kl = (td["action_log_prob"] - log_prob(model, td)).mean()
        torch.testing.assert_close(output["kl"], kl, **TOL)
        if kind == "PPO":
            assert output["stop"] == (kl > 0.015).float() and output["kl"] > 0.015  # the noise makes it large
    torch.testing.assert_close(loss.values(td), model.v(td["observation"]), **TOL)
    before = networks(loss)
    assert set(before) == {"actor_network", "critic_network"}
    optimizers.step(output, torch.optim.Adam(loss.parameters(), lr=1e-2))
    assert_changed(before, loss)
    if kind == "TRPO":  # KL(pi || pi_old), per dim, averaged
        loc, scale = model.gauss(td["observation"])
        expected = torch.distributions.kl_divergence(torch.distributions.Normal(loc, scale),
                                                     torch.distributions.Normal(td["loc"], td["scale"])).mean()
        torch.testing.assert_close(loss.kl(td), expected, **TOL)

    # What the agents record of the collecting policy: log pi_old(a|s) (and TRPO's loc, scale).
    fresh = batch()
    loss.record_old_policy(fresh)
    with torch.no_grad():
        torch.testing.assert_close(fresh["action_log_prob"], log_prob(model, fresh), **TOL)
        if kind == "TRPO":
            loc, scale = model.gauss(fresh["observation"])
            torch.testing.assert_close(fresh["loc"], loc, **TOL)
            torch.testing.assert_close(fresh["scale"], scale, **TOL)
        else:
            assert "loc" not in fresh.keys()


RENAMED = dict(obs="obs", act="act", reward="rew")
ON_POLICY_RENAMED = dict(advantage="adv", sample_log_prob="old", value="value_out", value_target="target")


@pytest.mark.parametrize("case", ["DDPG", "TD3", "D4PG", "TD4", "SAC", "MPO", "A2C", "PPO", "TRPO"])
def test_set_keys_renames_every_key_a_loss_reads(case):
    """Modules reading "obs"/"act" and a loss told set_keys(action="act", reward="rew", ...)
    give the loss of the default names; a key the loss does not read is refused. The
    on-policy losses rename every segment entry and the key the critic writes (their critic
    is a TensorDictSequential, so the loss reads V(s) by that key)."""
    on_policy = case in ("A2C", "PPO", "TRPO")

    def build(obs="observation", act="action", reward="reward", value="state_value"):
        if on_policy or case in ("SAC", "MPO"):
            model, _ = stock_stochastic(TanhNormal if case == "SAC" else IndependentNormal, 2 if case == "SAC" else 1,
                                        obs=obs, act=act)
        else:
            model = stock_deterministic(K if case in ("D4PG", "TD4") else 1, 2 if case in ("TD3", "TD4") else 1,
                                        obs=obs, act=act)
        critic = TensorDictSequential(ValueOperator(model.v, in_keys=[obs], out_keys=[value])) if on_policy else None
        loss = {"DDPG": lambda: losses.DDPGLoss(model.actor, model.critic),
                "TD3": lambda: losses.TD3Loss(model.actor, model.critic),
                "D4PG": lambda: losses.D4PGLoss(model.actor, model.critic, support=SUPPORT),
                "TD4": lambda: losses.TD4Loss(model.actor, model.critic, support=SUPPORT),
                "SAC": lambda: losses.SACLoss(model.actor, model.critic),
                "MPO": lambda: losses.MPOLoss(model.actor, model.critic, action_size=ACT),
                "A2C": lambda: losses.StochasticPolicyGradientLoss(model.actor, critic),
                "PPO": lambda: losses.ClippedRatioLoss(model.actor, critic),
                "TRPO": lambda: losses.TRPOLoss(model.actor, critic)}[case]()
        td = batch(obs=obs, act=act, reward=reward)
        if on_policy:
            td["action_log_prob"], td["loc"], td["scale"] = td["noise"] - 2, td[act] * 0.5, td[act].abs() + 0.5
        return loss, td

    loss, td = build()
    renamed_loss, renamed_td = build(**RENAMED, value=ON_POLICY_RENAMED["value"])
    keys = dict(action="act", reward="rew")
    if on_policy:
        keys = dict(action="act", **ON_POLICY_RENAMED, **(dict(loc="mu", scale="sigma") if case == "TRPO" else {}))
        for old, new in (("value_target", "target"), ("advantage", "adv"), ("action_log_prob", "old"),
                         ("loc", "mu"), ("scale", "sigma")):
            renamed_td.rename_key_(old, new)
    renamed_loss.set_keys(**keys)
    assert set(renamed_loss.in_keys) - set(renamed_td.keys(True, True)) == set(), renamed_loss.in_keys
    torch.manual_seed(1)
    expected = loss(td)
    torch.manual_seed(1)
    output = renamed_loss(renamed_td)
    assert {key for key in expected.keys() if key.startswith("loss_")} >= set(loss.out_keys) - {"v"}
    for key in expected.keys():
        if key.startswith("loss_"):
            torch.testing.assert_close(output[key], expected[key])
    if on_policy:  # the entries recorded at collection go under the renamed keys too
        if case == "TRPO":
            torch.testing.assert_close(renamed_loss.kl(renamed_td), loss.kl(td))
        fresh = renamed_td.exclude("old", "mu", "sigma")
        renamed_loss.record_old_policy(fresh)
        recorded = {"old", "mu", "sigma"} if case == "TRPO" else {"old"}
        assert recorded <= set(fresh.keys()) and not {"action_log_prob", "loc", "scale"} & set(fresh.keys())
    with pytest.raises(ValueError):
        renamed_loss.set_keys(observation="obs")


@pytest.mark.parametrize("name", ["DDPG", "TD3", "D4PG", "TD4", "SAC", "MPO"])
def test_soft_and_hard_update_equal_update_targets(name, recwarn):
    agent_module = getattr(agents, name.lower())
    make = {"D4PG": agent_module.default_loss if name == "D4PG" else None,
            "TD4": agents.td4.default_loss}.get(name) or getattr(losses, f"{name}Loss")
    pair = []
    for _ in range(2):
        model = tonic(agent_module)
        pair.append(make(model.actor, model.critic))
    with torch.no_grad():
        for first, second in zip(pair[0]._online_parameters, pair[1]._online_parameters):
            first.add_(torch.randn_like(first))  # the same new online weights in both
            second.copy_(first)
    updater = SoftUpdate(pair[1], tau=0.005)  # its init copies online into target: undo that
    with torch.no_grad():
        for first, second in zip(pair[0]._target_parameters, pair[1]._target_parameters):
            second.copy_(first)
    pair[0].update_targets()
    updater.step()
    for attribute in ("target_qvalue_network", "target_actor_network")[:1 if name == "SAC" else 2]:
        targets = [list(getattr(loss, attribute).parameters()) for loss in pair]
        assert all(torch.equal(a, b) for a, b in zip(*targets)), attribute
    assert any(not torch.equal(a, b) for a, b in zip(pair[0]._target_parameters, pair[0]._online_parameters))
    HardUpdate(pair[0], value_network_update_interval=1).step()
    assert all(torch.equal(a, b) for a, b in zip(pair[0]._target_parameters, pair[0]._online_parameters))
    pair[0](batch())
    assert not [w for w in recwarn if "target network updater" in str(w.message)]


@pytest.mark.parametrize("kind", ["TD3", "TD4"])
def test_importance_weights_enter_the_critic_loss_and_td_errors_are_written(kind):
    model = stock_deterministic(K if kind == "TD4" else 1, 2)
    loss = (losses.TD3Loss(model.actor, model.critic) if kind == "TD3"
            else losses.TD4Loss(model.actor, model.critic, support=SUPPORT))
    td = batch()
    torch.manual_seed(1)
    plain = td.clone()
    loss.critic_loss(plain)
    weighted = td.clone()
    weighted["priority_weight"] = torch.rand(B) * 2
    torch.manual_seed(1)
    value = loss.critic_loss(weighted)["loss_qvalue"]
    # By hand: the same per-sample errors, weighted, batch mean, summed over critics.
    torch.manual_seed(1)
    r, d = r_d(td)
    next_actions = smoothed(model, td["next", "observation"])
    if kind == "TD3":
        y = r + d * model.q(td["next", "observation"], next_actions)[..., 0].min(0).values
        errors = model.q(td["observation"], td["action"])[..., 0] - y
        per_sample, td_error = errors.square(), errors.abs().max(0).values
    else:
        probabilities = functional.softmax(model.q(td["next", "observation"], next_actions), -1)
        lowest = (probabilities * SUPPORT).sum(-1).argmin(0)
        target = projection(r[:, None] + d[:, None] * SUPPORT, probabilities[lowest, torch.arange(B)], SUPPORT)
        per_sample = -(target * functional.log_softmax(model.q(td["observation"], td["action"]), -1)).sum(-1)
        td_error = per_sample.max(0).values
    torch.testing.assert_close(value, (per_sample * weighted["priority_weight"]).mean(-1).sum(), **TOL)
    torch.testing.assert_close(weighted["td_error"], td_error.detach(), **TOL)
    assert not torch.allclose(value, loss.critic_loss(plain)["loss_qvalue"])


def collected(workers=1, steps=60, seed=0):
    g = torch.Generator().manual_seed(seed)
    flags = torch.zeros(workers, steps, 1, dtype=torch.bool)
    return TensorDict({"observation": torch.randn(workers, steps, OBS, generator=g),
                       "action": torch.rand(workers, steps, ACT, generator=g) * 2 - 1,
                       "next": {"observation": torch.randn(workers, steps, OBS, generator=g),
                                "reward": torch.randn(workers, steps, 1, generator=g), "terminated": flags,
                                "truncated": flags, "done": flags}}, batch_size=[workers, steps])


@pytest.mark.parametrize("name", ["SAC", "TD3", "TD4", "MPO", "PPO", "TRPO"])
def test_agents_take_a_users_torchrl_modules(name):
    """agents.X(model=ActorCritic(their modules)): the agent acts with their actor and trains
    those very modules (no copies)."""
    from torchrl.data import Bounded, Composite, Unbounded
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from tonic_trl import models, replays
    if name in ("SAC", "MPO", "PPO", "TRPO"):
        user, value = stock_stochastic(TanhNormal if name == "SAC" else IndependentNormal, 2 if name == "SAC" else 1)
        model = models.ActorCritic(user.actor, value if name in ("PPO", "TRPO") else user.critic)
    else:
        user = stock_deterministic(K if name == "TD4" else 1, 2, layer_norm=name == "TD3")
        model = models.ActorCritic(user.actor, user.critic)
    replay = (replays.Segment(size=60) if name in ("PPO", "TRPO")
              else replays.Buffer(steps_before_batches=50, batch_iterations=4, batch_size=8))
    extra = {"loss": lambda actor, critic: losses.TD4Loss(actor, critic, support=SUPPORT)} if name == "TD4" else {}
    agent = getattr(agents, name)(model=model, replay=replay, **extra)
    agent.initialize(Composite(observation=Unbounded((OBS,))), Bounded(-1, 1, shape=(ACT,)), seed=0)
    assert agent.model is model and agent.model.actor is user.actor
    trained = [p.detach().clone() for p in model.parameters()]
    metrics = agent.update(collected(), 60)
    assert all(torch.isfinite(value).all() for value in metrics.values() if torch.is_tensor(value))
    changed = [not torch.equal(a, b) for a, b in zip(trained, model.parameters())]
    assert any(changed[:len(list(model.actor.parameters()))]) and any(changed[len(list(model.actor.parameters())):])
    observation = TensorDict(observation=torch.randn(4, OBS), batch_size=[4])
    with set_exploration_type(agent.test_exploration):
        action = agent.test_policy(observation.clone())["action"]
    assert action.shape == (4, ACT)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        expected = user.actor(observation.clone())["action"]
    if agent.test_exploration == ExplorationType.DETERMINISTIC:
        torch.testing.assert_close(action, expected)
