"""The Atari presets on image specs: the models' shapes, gradients reaching the conv encoders
through the agents' own losses (PPO's shared encoder through both), and vector models refusing
images with one line."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite
from torchrl.envs.utils import ExplorationType, set_exploration_type

from tonic_trl import agents, replays
from tonic_trl.agents import atari


def specs(workers=2, actions=6):
    observation = Bounded(0, 255, (workers, 4, 84, 84), dtype=torch.uint8)
    return Composite(observation=observation, shape=(workers,)), Categorical(actions, (workers,), dtype=torch.int64)


def image_batch(agent, workers=2, steps=8, seed=0):
    """A collector-shaped batch [W, T] of random frames, acted on by the agent's policy."""
    generator = torch.Generator().manual_seed(seed)
    frames = torch.randint(0, 256, (workers, steps + 1, 4, 84, 84), dtype=torch.uint8, generator=generator)
    batch = TensorDict(observation=frames[:, :-1].clone(), batch_size=[workers, steps])
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        agent.policy(batch)
    flags = torch.zeros(workers, steps, 1, dtype=torch.bool)
    batch.set("next", TensorDict(observation=frames[:, 1:], reward=torch.randn(workers, steps, 1, generator=generator),
                                 done=flags, terminated=flags.clone(), truncated=flags.clone(),
                                 batch_size=[workers, steps]))
    return batch


def conv_weights(module):
    return [parameter for name, parameter in module.named_parameters() if "convs" in name]


@pytest.mark.parametrize("shared", [False, True])
def test_ppo_preset_trains_its_conv_encoders(shared):
    agent = atari.PPO(shared_encoder=shared, replay=replays.Segment(size=8, batch_iterations=1, batch_size=16,
                                                                    trace_decay=0.95))
    agent.initialize(*specs(), seed=0)
    actor_convs, critic_convs = conv_weights(agent.model.actor), conv_weights(agent.model.critic)
    assert (actor_convs[0] is critic_convs[0]) == shared
    batch = image_batch(agent)
    before = [weight.detach().clone() for weight in actor_convs + critic_convs]
    agent.update(batch, 16)
    after = actor_convs + critic_convs
    assert all(not torch.equal(old, new) for old, new in zip(before, after))  # every conv layer was stepped
    if shared:  # both losses reach the one encoder: its gradient is the sum of theirs
        loss = agent.loss
        data = agent.replay.batch.reshape(-1)
        grads = []
        for part in (loss.actor_loss, loss.critic_loss):
            agent.model.zero_grad()
            output = part(data)
            sum(value for key, value in output.items() if key.startswith("loss")).backward()
            grads.append(actor_convs[0].grad.clone())
        assert grads[0].abs().sum() > 0 and grads[1].abs().sum() > 0


def test_dqn_preset_steps_its_conv_encoder_from_the_frame_replay():
    replay = replays.FrameBuffer(frames=4, size=64, batch_iterations=2, batch_size=4, steps_before_batches=16,
                                 steps_between_batches=4)
    agent = atari.DQN(replay=replay)
    agent.initialize(*specs(), seed=0)
    assert isinstance(agent.replay, replays.FrameBuffer)
    network_convs = conv_weights(agent.model.critic)
    before = [weight.detach().clone() for weight in network_convs]
    frames = torch.randint(0, 256, (2, 6, 84, 84), dtype=torch.uint8)
    frames = torch.cat([frames[:, :1].expand(2, 3, 84, 84), frames], 1)  # FrameStack's: the first one repeated
    observations = torch.stack([frames[:, t:t + 4] for t in range(6)], 1)
    batch = TensorDict(observation=observations[:, :-1].clone(), batch_size=[2, 5])
    with torch.no_grad():
        agent.policy(batch)
    flags = torch.zeros(2, 5, 1, dtype=torch.bool)
    batch.set("next", TensorDict(observation=observations[:, 1:].clone(), reward=torch.ones(2, 5, 1), done=flags,
                                 terminated=flags.clone(), truncated=flags.clone(), batch_size=[2, 5]))
    agent.update(batch, 10)
    metrics = agent.update(batch, 20)  # 20 steps: past the first 16, a phase
    assert "critic/loss" in metrics or any(key.startswith("critic") for key in metrics)
    assert all(not torch.equal(old, new) for old, new in zip(before, network_convs))


def test_vector_models_refuse_image_observations_in_one_line():
    with pytest.raises(ValueError, match=r"image observations \(4, 84, 84\) need a conv encoder"):
        agents.DQN().initialize(*specs(), seed=0)
    with pytest.raises(ValueError, match="need image observations"):
        atari.q_model(3, 2)
