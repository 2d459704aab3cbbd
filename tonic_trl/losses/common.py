"""What the losses share: reading any TorchRL module, the target networks that TorchRL's
`SoftUpdate`/`HardUpdate` find, and the off-policy loss protocol.

Networks are TensorDict modules read by their `in_keys`. A plain `TensorDictModule`
(`ValueOperator`, `Actor`, ours) is called on its module directly, which is what its
forward does, without building a TensorDict; anything else (a `TensorDictSequential`, a
custom module) is called on a TensorDict of its inputs. The loss's own keys
(`set_keys`) name the batch entries it reads itself: the action, reward, discount,
terminated flag, priorities, and the key a critic writes.
"""

import contextlib
import copy

import torch
from tensordict import TensorDict, TensorDictParams
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.objectives import LossModule

from tonic_trl.models.ensemble import Ensemble
from tonic_trl.models.policies import DeterministicActor, GaussianActor

_PLAIN_FORWARDS = (TensorDictModule.forward, DeterministicActor.forward)


def _is_plain(network):
    return (isinstance(network, TensorDictModule) and type(network).forward in _PLAIN_FORWARDS
            and network._kwargs is None and network.method is None and not network.method_kwargs)


def evaluate(network, inputs, out_key):
    """`network`'s output `out_key` for `inputs` (in_key -> tensor, all with the same batch dims)."""
    if _is_plain(network):
        return network.module(*(inputs[key] for key in network.in_keys))
    batch = next(iter(inputs.values())).shape[:-1]
    return network(TensorDict(dict(inputs), batch_size=batch)).get(out_key)


def inputs(network, tensordict, **replaced):
    """The entries of `tensordict` that `network` reads, with some replaced (e.g. the action)."""
    return {key: replaced[key] if key in replaced else tensordict.get(key) for key in network.in_keys}


def distribution(actor, tensordict):
    """pi(. | s) of a ProbabilisticActor (a stock one writes its distribution's parameters
    into the TensorDict it is given: it gets a shallow copy)."""
    if isinstance(actor, GaussianActor):
        return actor.get_dist(tensordict)
    return actor.get_dist(tensordict.select(*actor.in_keys))


def gaussian(distribution):
    """The diagonal Gaussian under a policy's distribution (Independent, tanh-transformed)."""
    while not isinstance(distribution, torch.distributions.Normal):
        if not hasattr(distribution, "base_dist"):
            raise TypeError(f"expected a Gaussian policy (Normal, IndependentNormal, TanhNormal), "
                            f"got {type(distribution).__name__}")
        distribution = distribution.base_dist
    return distribution


def categorical(distribution):
    """Whether a policy's distribution is over discrete actions (an index per sample)."""
    return isinstance(distribution, torch.distributions.Categorical)


def log_prob(distribution, actions):
    """log pi(a | s) summed over the action dims, whichever way the distribution reports it
    (a categorical's index actions have no action dim)."""
    value = distribution.log_prob(actions)
    return value.sum(-1) if value.dim() == actions.dim() and not categorical(distribution) else value


def entropy(distribution):
    """The policy's entropy: a categorical's, or the mean over dims of the Gaussian's under it."""
    return distribution.entropy() if categorical(distribution) else gaussian(distribution).entropy()


def policy_parameters(distribution):
    """The entries that rebuild pi(. | s) later (TRPO's KL to the collecting policy):
    {"logits"} of a categorical, {"loc", "scale"} of the Gaussian under any other."""
    if categorical(distribution):
        return {"logits": distribution.logits}
    normal = gaussian(distribution)
    return {"loc": normal.loc, "scale": normal.scale}


def frozen_copy(module):
    copied = copy.deepcopy(module)  # deepcopy keeps a shared normalizer shared
    copied.requires_grad_(False)
    return copied


@contextlib.contextmanager
def no_weight_gradients(module):
    """Evaluates `module` with its parameters treated as constants (an actor loss through a critic).
    `module` may also be a list of its parameters, listed once (module.parameters() walks the tree)."""
    parameters = module.parameters() if isinstance(module, nn.Module) else module
    parameters = [parameter for parameter in parameters if parameter.requires_grad]
    for parameter in parameters:
        parameter.requires_grad_(False)
    try:
        yield
    finally:
        for parameter in parameters:
            parameter.requires_grad_(True)


class OffPolicyLoss(LossModule):
    """An actor and critics with target copies: the base of the DDPG family, SAC and MPO.

    `qvalue_network` is one critic, a list of critics (used as given, each trained), or a
    critic over a `models.Ensemble` (one module computing several critics, [N, *batch, K]).
    One critic with `num_qvalue_nets` > 1 gets freshly initialized copies, as TorchRL's
    losses do. The targets are frozen copies; their parameters are exposed as
    `target_actor_network_params` / `target_qvalue_network_params` (the same tensors), next
    to `actor_network_params` / `qvalue_network_params`, which is what SoftUpdate steps.

    Protocol: `critic_loss(td)` and `actor_loss(td)` return dicts whose loss_* entries an
    agent steps in its own order (`optimizers.step`); `forward(td)` returns both in one TensorDict
    (summable: the actor loss gets no critic-weight gradients).
    """

    def __init__(self, actor_network, qvalue_network, num_qvalue_nets=1, target_coeff=0.005, gamma=0.99,
                 target_actor=True):
        super().__init__()
        self.actor_network = actor_network
        networks = list(qvalue_network) if isinstance(qvalue_network, (list, tuple, nn.ModuleList)) \
            else [qvalue_network]
        if len(networks) == 1 and not self._stacked(networks[0]) and num_qvalue_nets > 1:
            networks = _fresh_copies(networks[0], num_qvalue_nets)
        self.qvalue_network = nn.ModuleList(networks)
        self.target_coeff, self.gamma = target_coeff, gamma
        names = ("actor_network", "qvalue_network") if target_actor else ("qvalue_network",)
        for name in names:  # the target modules stay out of the state_dict: their parameters are in it
            target = frozen_copy(getattr(self, name))
            self.__dict__["target_" + name] = target
            setattr(self, f"target_{name}_params", TensorDictParams(TensorDict.from_module(target), no_convert=True))
            self._has_update_associated[name] = True  # update_targets() is the updater
        self._online_parameters, self._target_parameters = [], []
        for name in names:
            for source, target in zip(getattr(self, name).parameters(), getattr(self, "target_" + name).parameters()):
                if source.requires_grad:
                    self._online_parameters.append(source)
                    self._target_parameters.append(target)
        self._critic_parameters = list(self.qvalue_network.parameters())  # for no_weight_gradients
        # How critic_outputs calls each critic (read once: the module lookups cost more than the call).
        self._critic_calls = {False: _calls(self.qvalue_network), True: _calls(self.target_qvalue_network)}

    @property
    def actor_network_params(self):
        return TensorDict.from_module(self.actor_network)

    @property
    def qvalue_network_params(self):
        return TensorDict.from_module(self.qvalue_network)

    @property
    def out_keys(self):
        return ["loss_actor", "loss_qvalue"]

    @torch.no_grad()
    def update_targets(self):
        """target <- (1 - target_coeff) target + target_coeff online (what SoftUpdate(tau) does)."""
        torch._foreach_lerp_(self._target_parameters, self._online_parameters, self.target_coeff)

    # Reading the batch.
    def discount(self, tensordict):
        """d: the replay's ("next", "discount") = gamma^k (1 - terminated), else gamma (1 - terminated)."""
        keys = self.tensor_keys
        discount = tensordict.get(("next", keys.discount), None)
        if discount is None:
            discount = self.gamma * (~tensordict.get(("next", keys.terminated))).to(torch.float32)
        return discount[..., 0]

    def reward(self, tensordict):
        return tensordict.get(("next", self.tensor_keys.reward))[..., 0]

    def reduce(self, losses, td_errors, tensordict):
        """The critic loss from per-critic, per-sample losses [N, B]: the sum over critics of
        the batch mean, each sample weighted by the batch's importance weight, if any
        (prioritized replay). The per-sample TD errors [N, B] (their largest over the
        critics) go to the batch's priority entry."""
        keys = self.tensor_keys
        tensordict.set(keys.priority, td_errors.detach().max(0).values)
        weights = tensordict.get(keys.priority_weight, None)
        return (losses if weights is None else losses * weights).mean(-1).sum()

    # The networks.
    @staticmethod
    def _stacked(network):
        return isinstance(getattr(network, "module", None), Ensemble)

    def action(self, tensordict, target=False):
        actor = self.target_actor_network if target else self.actor_network
        return evaluate(actor, inputs(actor, tensordict), self.tensor_keys.action)

    def critic_outputs(self, tensordict, action=None, target=False, first=False):
        """Every critic's output at (s, a) (a: the batch's action unless given), [N, *batch, K];
        with first=True critic 1's alone, [1, *batch, K], with its weights as constants."""
        critics = self.target_qvalue_network if target else self.qvalue_network
        value_key = self.tensor_keys.state_action_value
        replaced = {} if action is None else {self.tensor_keys.action: action}
        if first:
            critic = critics[0]
            if self._stacked(critic):
                with critic.module.member(0):
                    return evaluate(critic, inputs(critic, tensordict, **replaced), value_key)
            with no_weight_gradients(critic):
                return evaluate(critic, inputs(critic, tensordict, **replaced), value_key)[None]
        calls = self._critic_calls[target]
        if calls[0] is not critics:  # the critics were replaced after the loss was built
            calls = self._critic_calls[target] = _calls(critics)
        outputs = []
        for critic, module, keys, stacked in calls[1]:
            if module is None:
                output = evaluate(critic, inputs(critic, tensordict, **replaced), value_key)
            else:  # a plain TensorDictModule: its forward is module(*in_keys)
                output = module(*(replaced[key] if key in replaced else tensordict.get(key) for key in keys))
            outputs.append(output if stacked else output[None])
        return outputs[0] if len(outputs) == 1 else torch.cat(outputs)

    def forward(self, tensordict):
        critic = self.critic_loss(tensordict)
        actor = self.actor_loss(tensordict)
        return TensorDict({**{key: value if key.startswith("loss_") else value.detach() for key, value in critic.items()},
                           **{key: value if key.startswith("loss_") else value.detach() for key, value in actor.items()}})


def _calls(critics):
    """(critics, [(critic, its module if plain else None, its in_keys, stacked)]): how each is called."""
    return critics, [(critic, critic.module if _is_plain(critic) else None, tuple(critic.in_keys),
                      OffPolicyLoss._stacked(critic)) for critic in critics]


def _fresh_copies(network, number):
    """`number` critics like `network`, each freshly initialized (as TorchRL's losses do)."""
    copies = [network]
    for _ in range(number - 1):
        copied = copy.deepcopy(network)
        for layer in copied.modules():
            if hasattr(layer, "reset_parameters"):
                layer.reset_parameters()
        copies.append(copied)
    return copies
