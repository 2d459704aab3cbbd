"""MPO (Abdolmaleki et al., 2018, https://arxiv.org/abs/1806.06920; action penalization from
MO-MPO, https://arxiv.org/abs/2005.07513), as in Tonic: DDPG's replay loop with a Gaussian
actor improved by MPO's E- and M-steps, and an ExpectedSARSA critic."""

import torch

from tonic_trl import losses, models, normalizers, optimizers, replays, seeding
from tonic_trl.agents import ddpg


def default_model(observation_size, action_size):
    normalizer = normalizers.mean_std(observation_size)
    torso = models.MLP(models.flat_size(observation_size), (256, 256), torch.nn.ReLU)
    head = models.GaussianPolicyHead(256, action_size)  # loc tanh, scale in [1e-4, 1]
    network = models.Network(models.ObservationEncoder(normalizer), torso, head)
    return models.ActorCritic(models.GaussianActor(network), ddpg.critics(observation_size, action_size, normalizer),
                              normalizer)


class MPO(ddpg.DDPG):
    """Maximum a Posteriori Policy Optimisation with Tonic's defaults (`losses.MPOLoss`).

    Acts by sampling its Gaussian policy from the first step (no uniform warm-up, no
    exploration noise); the replay keeps the unclipped samples, the env clips them. 5-step
    returns. Each batch: a critic step (Adam 3e-4), an actor step (Adam 3e-4) together with
    a step of the duals (their own Adam 1e-2; Tonic built that one from `actor_optimizer`
    whenever one was given, ignoring `dual_optimizer`), then a soft target update of actor
    and critic. Test action: the Gaussian's mean. The duals are in the checkpoint (Tonic
    lost them), with the dual optimizer's state.
    """

    def __init__(self, model=None, replay=None, loss=None, actor_optimizer=None, dual_optimizer=None,
                 critic_optimizer=None, **options):
        super().__init__(model=model or default_model,
                         replay=replays.Buffer(return_steps=5) if replay is None else replay,
                         loss=loss or (lambda actor, critic: losses.MPOLoss(actor, critic, self.action_size)),
                         actor_optimizer=actor_optimizer or optimizers.adam(3e-4),
                         critic_optimizer=critic_optimizer or optimizers.adam(3e-4), **options)
        self.dual_optimizer_fn = dual_optimizer or optimizers.adam(1e-2)
        self.exploration = None  # set by initialize: the policy's own sampler

    def initialize(self, observation_spec, action_spec, seed=None):
        self.action_size = self.action_size_of(action_spec)  # the duals' shape
        super().initialize(observation_spec, action_spec, seed)
        self.dual_optimizer = self.dual_optimizer_fn(self.loss.dual_parameters())

    def _policies(self, action_size, seed):
        # Samples under ExplorationType.RANDOM (training), the mean otherwise (tests). It
        # stands in DDPG's "exploration" place: the loop sets its (unused) step counter and
        # saves its generator with the agent.
        actor = self.model.actor
        self.exploration = actor.acting(seeding.derive(seed, 2)) if isinstance(actor, models.SamplingActor) else actor
        return self.exploration, self.exploration

    def _actor_step(self, batch):
        # One backward pass on policy, KL and dual terms, then both optimizers.
        return optimizers.step(self.loss.actor_loss(batch), self.actor_optimizer, self.dual_optimizer)

    def stateful(self):
        return {**super().stateful(), "dual_optimizer": self.dual_optimizer}
