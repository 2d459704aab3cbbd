"""SAC (Haarnoja et al., 2018, https://arxiv.org/abs/1801.01290), as in Tonic: DDPG's loop
with a tanh-squashed Gaussian actor, twin critics and a fixed entropy coefficient."""

import torch
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.envs.utils import ExplorationType, exploration_type

from tonic_trl import explorations, losses, models, normalizers, optimizers, seeding
from tonic_trl.agents import ddpg


def default_model(observation_size, action_size):
    normalizer = normalizers.MeanStd(shape=observation_size)
    actor = models.Network(models.ObservationEncoder(normalizer), models.MLP(observation_size, (256, 256), nn.ReLU),
                           models.GaussianPolicyHead(256, action_size, loc_activation=nn.Identity()))
    return dict(actor=actor, critics=[ddpg.critic(observation_size, action_size, normalizer) for _ in range(2)],
                normalizer=normalizer)  # the pre-tanh loc is unbounded, its scale in [1e-4, 1]


class SquashedGaussianPolicy(TensorDictModuleBase):
    """Writes "action": tanh(loc + scale * N(0, 1)) under ExplorationType.RANDOM (noise from
    its own generator, saved in its state_dict), tanh(loc) otherwise (Tonic's test action).
    The network, observation -> (loc, scale), is held by reference."""

    in_keys, out_keys = ["observation"], ["action"]

    def __init__(self, network, seed=None):
        super().__init__()
        object.__setattr__(self, "network", network)
        self.generator = torch.Generator()
        self.generator.manual_seed(int(seed) if seed is not None else torch.seed())

    @torch.no_grad()
    def forward(self, tensordict):
        loc, scale = self.network(tensordict.get("observation"))
        if exploration_type() == ExplorationType.RANDOM:
            loc = loc + scale * torch.randn(loc.shape, generator=self.generator)
        tensordict.set("action", torch.tanh(loc))
        return tensordict

    def get_extra_state(self):
        return {"generator": self.generator.get_state()}

    def set_extra_state(self, state):
        self.generator.set_state(state["generator"])


class SAC(ddpg.DDPG):
    """Soft Actor-Critic with Tonic's defaults: alpha 0.2 fixed, MSE, every batch a critic
    step, an actor step and a soft target update (tau 0.005), uniform actions for the first
    20k steps, then samples of the policy; test action tanh(mean).

    `lr` is the one Adam learning rate of actor and critics: 3e-4 as Tonic's torch SAC (and
    SB3/CleanRL); the published Tonic benchmark (TensorFlow) used `lr=1e-3`.
    `alpha="auto"` learns the entropy coefficient (from 1, towards entropy -|A|), saved in
    checkpoints with its optimizer state (it shares the actor's Adam)."""

    def __init__(self, model=None, replay=None, exploration=None, loss=None, actor_optimizer=None,
                 critic_optimizer=None, lr=3e-4, alpha=0.2):
        super().__init__(model=model or default_model, replay=replay,
                         exploration=exploration if exploration is not None else explorations.NoActionNoise(),
                         loss=loss or (lambda actor, critics: losses.SACLoss(actor, critics, alpha=alpha)),
                         actor_optimizer=actor_optimizer or optimizers.adam(lr),
                         critic_optimizer=critic_optimizer or optimizers.adam(lr))

    def _actor_parameters(self):  # a learned log alpha is stepped with the actor
        return [*super()._actor_parameters(), *([self.loss.log_alpha] if self.loss.learn_alpha else [])]

    def _policies(self, action_size, seed):
        # DDPG's policies act with the actor's output; SAC's squash (a sample of) its Gaussian.
        test_policy = SquashedGaussianPolicy(self.loss.actor_network, seeding.derive(seed, 3))
        return test_policy, self.exploration.initialize(test_policy, action_size, seeding.derive(seed, 2))

    def stateful(self):
        return {**super().stateful(), "policy": self.test_policy}
