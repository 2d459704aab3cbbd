"""D4PG (Barth-Maron et al., 2018, https://arxiv.org/abs/1804.08617) as in Tonic: DDPG with
a categorical critic and 5-step returns (single process)."""

from tonic_trl import losses, models, normalizers, replays
from tonic_trl.agents import ddpg

critic_head = models.DistributionalValueHead  # over Tonic's support, the losses' default (`models.heads.support`)


def default_model(observation_size, action_size):
    normalizer = normalizers.mean_std(observation_size)
    return models.ActorCritic(ddpg.actor(observation_size, action_size, normalizer),
                              ddpg.critics(observation_size, action_size, normalizer, 1, critic_head), normalizer)


def default_loss(actor, critic):
    return losses.D4PGLoss(actor, critic)


class D4PG(ddpg.DDPG):
    """Cross-entropy to the projected target distribution; the actor maximizes the mean."""

    def __init__(self, model=None, replay=None, loss=None, **options):  # the rest as DDPG's
        replay = replays.Buffer(return_steps=5) if replay is None else replay  # 5-step returns
        super().__init__(model=model or default_model, replay=replay, loss=loss or default_loss, **options)
