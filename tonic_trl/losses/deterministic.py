"""DDPG's, TD3's and DrQ-v2's losses (Tonic's DeterministicQLearning, TwinCriticDeterministicQLearning
and DeterministicPolicyGradient updaters) as TorchRL `LossModule`s.

The actor is a TensorDict module writing the action (in [-1, 1], or the bounds of
`action_spec`); a critic reads the observation and the action by its in_keys and writes
"state_action_value" [..., 1] (`OffPolicyLoss` says how modules, lists of critics and
ensembles are read, and where the discount comes from).

A batch holds the actor's and critics' inputs, the action, ("next", ...) of them,
("next", "reward") and either ("next", "discount") = gamma^k (1 - terminated), as
`replays.Buffer` stores it, or ("next", "terminated") (a TorchRL replay; with TorchRL's
MultiStep, its "steps_to_next_obs"). With a "priority_weight" entry (prioritized replay)
each sample's critic error is weighted by it; the per-sample TD error |Q - y| (the largest
over critics) is written to the batch's "td_error".

TorchRL's DDPGLoss/TD3Loss were not used: they need `delay_actor=True` and
`loss_function="l2"` to match Tonic, and cost more per update (benchmark/results/speed_offpolicy.md).
"""

from dataclasses import dataclass

import torch
from tensordict.utils import NestedKey

from tonic_trl.losses.actions import action_bounds, register_action_bounds
from tonic_trl.losses.common import OffPolicyLoss, TransitionKeys, distance, no_weight_gradients, reduce_batch


class DDPGLoss(OffPolicyLoss):
    """Critic: y = r + d Q'(s', mu'(s')) (target actor and critic), loss sum_i mean_batch rho(Q_i(s, a) - y_i)
    (each critic of an ensemble on its own target; rho: `loss_function`, Tonic's squared error by
    default). Actor: -mean_batch Q_1(s, mu(s)).

    TorchRL's keywords: `value_network` (our `qvalue_network`), `delay_actor` (a target actor,
    True as Tonic), `delay_value` (a target critic), and `OffPolicyLoss`'s `loss_function`,
    `reduction`, `priority_key`, `use_prioritized_weights`."""

    @dataclass
    class _AcceptedKeys(TransitionKeys):
        state_action_value: NestedKey = "state_action_value"

    default_keys = _AcceptedKeys

    def __init__(self, actor_network, qvalue_network=None, num_qvalue_nets=1, target_coeff=0.005, gamma=0.99, *,
                 value_network=None, delay_actor=True, delay_value=True, **options):
        super().__init__(actor_network, _one_of(qvalue_network, value_network), num_qvalue_nets, target_coeff, gamma,
                         target_actor=delay_actor, target_qvalue=delay_value, **options)

    def values(self, outputs):
        """Critic outputs [N, *batch, 1] -> values [N, *batch]."""
        return outputs[..., 0]

    def next_action(self, next_state):
        """a' = mu'(s')."""
        return self.action(next_state, target=True)

    def target_values(self, tensordict):
        """y = r + d Q'(s', a'), one per critic [N, *batch]."""
        next_state = self.next_state(tensordict)
        next_values = self.values(self.critic_outputs(next_state, self.next_action(next_state), target=True))
        return self.reward(tensordict) + self.discount(tensordict) * next_values

    def critic_loss(self, tensordict):
        with torch.no_grad():
            targets = self.target_values(tensordict)
        values = self.values(self.critic_outputs(tensordict))
        errors = values - targets
        return {"loss_qvalue": self.reduce(distance(errors, self.loss_function), errors.abs, tensordict),
                **_means(values)}

    def actor_loss(self, tensordict):
        values = self.values(self.critic_outputs(tensordict, self.action(tensordict), first=True))
        return {"loss_actor": -reduce_batch(values[0], self.reduction)}


class TD3Loss(DDPGLoss):
    """DDPG with twin critics and target policy smoothing: a' = clip(mu'(s') + clip(0.2 e,
    -0.5, 0.5), low, high), y = r + d min(Q1', Q2')(s', a'), loss MSE(Q1, y) + MSE(Q2, y). The
    actor uses critic 1; the delay of actor and target updates is the agent's.

    [low, high] are the action bounds: `bounds` or `action_spec` (TorchRL's keywords), else
    the actor's Bounded `spec` where it has one, else [-1, 1] (Tonic's stack). TorchRL's
    `policy_noise` / `noise_clip` are `target_action_noise` / `target_action_noise_clip`,
    `delay_qvalue` is DDPG's `delay_value`."""

    def __init__(self, actor_network, qvalue_network=None, num_qvalue_nets=2, target_coeff=0.005, gamma=0.99,
                 target_action_noise=0.2, target_action_noise_clip=0.5, *, action_spec=None, bounds=None,
                 policy_noise=None, noise_clip=None, delay_actor=True, delay_qvalue=True, **options):
        super().__init__(actor_network, qvalue_network, num_qvalue_nets, target_coeff, gamma,
                         delay_actor=delay_actor, delay_value=delay_qvalue, **options)
        self.target_action_noise = _alias(target_action_noise, 0.2, policy_noise, "target_action_noise", "policy_noise")
        self.target_action_noise_clip = _alias(target_action_noise_clip, 0.5, noise_clip, "target_action_noise_clip",
                                               "noise_clip")
        register_action_bounds(self, action_bounds(action_spec, bounds, actor_network, self.tensor_keys.action))

    def clipped_noise(self, actions):
        """clip(sigma e, -c, c), e ~ N(0, 1) of `actions`' shape (sigma, c: target_action_noise, _clip)."""
        return (torch.randn_like(actions) * self.target_action_noise).clamp(
            -self.target_action_noise_clip, self.target_action_noise_clip)

    def next_action(self, next_state):
        actions = super().next_action(next_state)
        return (actions + self.clipped_noise(actions)).clamp(self.action_low, self.action_high)

    def target_values(self, tensordict):
        """y = r + d min(Q1', Q2')(s', a'), [*batch]."""
        next_state = self.next_state(tensordict)
        next_values = self.values(self.critic_outputs(next_state, self.next_action(next_state), target=True))
        return self.reward(tensordict) + self.discount(tensordict) * next_values.min(0).values


class DrQv2Loss(TD3Loss):
    """DrQ-v2's TD3 (Yarats et al. 2021, https://arxiv.org/abs/2107.09645, section 3), on
    encoded observations (the agent encodes them, `agents.DrQv2`). Critic: TD3's, with no target
    actor: y = r + d min(Q1', Q2')(s', a'), a' = clip(mu(s') + clip(sigma e, -c, c), low, high),
    loss MSE(Q1, y) + MSE(Q2, y). Actor: -mean_batch min(Q1, Q2)(s, a~), a~ = clip(mu(s) +
    clip(sigma e, -c, c), low, high) with the gradient of the clip to the bounds passed straight
    through (their TruncatedNormal), the critics' weights as constants. sigma is
    `target_action_noise` (the agent sets it from its schedule), c `target_action_noise_clip`
    (0.3, theirs); `target_coeff` is their critic_target_tau, 0.01. sigma is a 0-d buffer, set in
    place (`fill_`), so that a compiled loss does not recompile at each new value."""

    def __init__(self, actor_network, qvalue_network=None, num_qvalue_nets=2, target_coeff=0.01, gamma=0.99,
                 target_action_noise=1.0, target_action_noise_clip=0.3, *, delay_actor=False, **options):
        super().__init__(actor_network, qvalue_network, num_qvalue_nets, target_coeff, gamma, target_action_noise,
                         target_action_noise_clip, delay_actor=delay_actor, **options)
        sigma = float(self.target_action_noise)
        del self.target_action_noise
        self.register_buffer("target_action_noise", torch.tensor(sigma))

    def actor_loss(self, tensordict):
        noisy = self.action(tensordict)
        noisy = noisy + self.clipped_noise(noisy)
        noisy = noisy + (noisy.clamp(self.action_low, self.action_high) - noisy).detach()
        with no_weight_gradients(self.qvalue_network):
            values = self.values(self.critic_outputs(tensordict, noisy))
        return {"loss_actor": -reduce_batch(values.min(0).values, self.reduction)}


def _one_of(qvalue_network, value_network):
    """The critic given by our name or TorchRL's."""
    if (qvalue_network is None) == (value_network is None):
        raise TypeError("give the critic as qvalue_network (or TorchRL's value_network), once")
    return qvalue_network if value_network is None else value_network


def _alias(value, default, alias, name, alias_name):
    """A hyperparameter given by our name or TorchRL's alias (not both, unless equal)."""
    if alias is None:
        return value
    if value != default and value != alias:
        raise ValueError(f"{name} and {alias_name} name one hyperparameter: give one")
    return alias


def _means(values):
    """The critics' batch-mean values [N, *batch] -> "q" for one, "q1", "q2", ... for several."""
    values = values.detach().flatten(1).mean(1)
    if values.shape[0] == 1:
        return {"q": values[0]}
    return {f"q{index + 1}": value for index, value in enumerate(values.unbind(0))}  # (one op, not a select each)
