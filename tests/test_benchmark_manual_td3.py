"""The benchmark's hand-differentiated TD3 (speed_offpolicy.ManualTD3) computes the same
gradients as autograd on the same losses, so its speed is a speed of the same maths."""

import torch

from benchmark.speed_offpolicy import GAMMA, ManualTD3


def autograd_gradients(td3, batch, noise):
    observations, actions, rewards, next_observations, terminals = batch
    critic = [tensor.clone().requires_grad_() for tensor in td3.critic]
    actor = [tensor.clone().requires_grad_() for tensor in td3.actor]

    def actor_forward(parameters, inputs):
        w1, b1, w2, b2, w3, b3 = parameters
        return torch.tanh(torch.relu(torch.relu(inputs @ w1 + b1) @ w2 + b2) @ w3 + b3)

    def critic_forward(parameters, inputs, member):  # one member, written plainly
        w1, b1, w2, b2, w3, b3 = (tensor[member] for tensor in parameters)
        return (torch.relu(torch.relu(inputs @ w1 + b1) @ w2 + b2) @ w3 + b3)[:, 0]

    with torch.no_grad():
        next_actions = (actor_forward(td3.target_actor, next_observations) + noise).clamp(-1, 1)
        next_inputs = torch.cat([next_observations, next_actions], -1)
        next_values = torch.minimum(*(critic_forward(td3.target_critic, next_inputs, m) for m in range(2)))
        y = rewards + (1 - terminals) * GAMMA * next_values
    inputs = torch.cat([observations, actions], -1)
    critic_loss = sum(((critic_forward(critic, inputs, m) - y) ** 2).mean() for m in range(2))
    critic_grads = torch.autograd.grad(critic_loss, critic)
    actor_loss = -critic_forward([t.detach() for t in critic], torch.cat([observations, actor_forward(actor, observations)],
                                                                       -1), 0).mean()
    actor_grads = torch.autograd.grad(actor_loss, actor)
    return critic_grads, actor_grads


def test_manual_td3_gradients_equal_autograd():
    torch.manual_seed(0)
    td3 = ManualTD3(observation_size=5, action_size=2)
    for group in (td3.target_actor, td3.target_critic):  # targets unlike the online networks
        for tensor in group:
            tensor.add_(0.05 * torch.randn_like(tensor))
    batch = (torch.randn(8, 5), torch.rand(8, 2) * 2 - 1, torch.randn(8), torch.randn(8, 5),
             torch.tensor([0.0, 1.0] * 4))
    torch.manual_seed(1)
    critic_grads = td3.critic_gradients(*batch)
    torch.manual_seed(1)
    noise = (torch.randn(8, 2) * 0.2).clamp(-0.5, 0.5)  # the same target noise draw
    expected_critic, expected_actor = autograd_gradients(td3, batch, noise)
    for grad, expected in zip(critic_grads, expected_critic):
        assert torch.allclose(grad.reshape(expected.shape), expected, atol=1e-6)
    for grad, expected in zip(td3.actor_gradients(batch[0]), expected_actor):
        assert torch.allclose(grad, expected, atol=1e-6)
