"""SAC (Haarnoja et al., 2018, https://arxiv.org/abs/1801.01290), as in Tonic: DDPG's loop
with a tanh-squashed Gaussian actor, twin critics and a fixed entropy coefficient."""

from torch import nn

from tonic_trl import explorations, losses, models, normalizers, optimizers, seeding
from tonic_trl.agents import ddpg


def default_model(observation_size, action_size):
    normalizer = normalizers.mean_std(observation_size)
    torso = models.MLP(models.flat_size(observation_size), (256, 256), nn.ReLU)
    head = models.GaussianPolicyHead(256, action_size, loc_activation=None)
    network = models.Network(models.ObservationEncoder(normalizer), torso, head)
    return models.ActorCritic(models.GaussianActor(network, models.TanhNormal),  # the pre-tanh loc is unbounded
                              ddpg.critics(observation_size, action_size, normalizer, 2), normalizer)


class SAC(ddpg.DDPG):
    """Soft Actor-Critic with Tonic's defaults: alpha 0.2 fixed, MSE, every batch a critic
    step, an actor step and a soft target update (tau 0.005), uniform actions for the first
    20k steps, then samples of the policy; test action tanh(mean).

    `model`'s actor is a ProbabilisticActor (e.g. TorchRL's with TanhNormal; tonic_trl's
    `GaussianActor` acts through a sampler with its own generator). `lr` is the one Adam learning rate of
    actor and critics: 3e-4 as Tonic's torch SAC (and SB3/CleanRL); the published Tonic
    benchmark (TensorFlow) used `lr=1e-3`. `alpha="auto"` learns the entropy coefficient
    (from 1, towards entropy -|A|), saved in checkpoints with its optimizer state (it
    shares the actor's Adam)."""

    def __init__(self, model=None, replay=None, exploration=None, loss=None, actor_optimizer=None,
                 critic_optimizer=None, lr=3e-4, alpha=0.2, **options):
        super().__init__(model=model or default_model, replay=replay,
                         exploration=exploration if exploration is not None else explorations.NoActionNoise(),
                         loss=loss or (lambda actor, critic: losses.SACLoss(actor, critic, alpha=alpha)),
                         actor_optimizer=actor_optimizer or optimizers.adam(lr),
                         critic_optimizer=critic_optimizer or optimizers.adam(lr), **options)

    def _actor_parameters(self):  # a learned log alpha is stepped with the actor
        return [*super()._actor_parameters(), *([self.loss.log_alpha] if self.loss.learn_alpha else [])]

    def _policies(self, action_size, seed):
        # The exploration samples the policy: tonic_trl's actor through its sampler (own generator).
        actor = self.model.actor
        test_policy = actor.acting(seeding.derive(seed, 3)) if isinstance(actor, models.SamplingActor) else actor
        return test_policy, self.exploration.initialize(test_policy, action_size, seeding.derive(seed, 2))
