"""TD4 (Pardo, 2020, https://arxiv.org/abs/2011.07537): TD3 with D4PG's categorical
critics and 5-step returns. Tonic has it in TensorFlow only; this follows that code."""

from tonic_trl import losses, models, normalizers, replays
from tonic_trl.agents import d4pg, ddpg, td3


def default_model(observation_size, action_size):
    normalizer = normalizers.mean_std(observation_size)
    return models.ActorCritic(ddpg.actor(observation_size, action_size, normalizer),
                              ddpg.critics(observation_size, action_size, normalizer, 2, d4pg.critic_head),
                              normalizer)


def default_loss(actor, critic):
    return losses.TD4Loss(actor, critic)


class TD4(td3.TD3):
    """Per sample, the target distribution of the target critic with the lower mean trains
    both critics; the actor maximizes critic 1's mean; delay 2 as TD3."""

    def __init__(self, model=None, replay=None, loss=None, **options):  # the rest as TD3's
        replay = replays.Buffer(return_steps=5) if replay is None else replay  # 5-step returns
        super().__init__(model=model or default_model, replay=replay, loss=loss or default_loss, **options)
