"""Off-policy speed on HalfCheetah-v5 (TD3 or SAC): tonic_trl next to Stable-Baselines3 and
hand-written pure-torch loops, in one script run.

    nice -n 5 python benchmark/speed_offpolicy.py --algorithm td3 --rounds 3 --threads 1
    nice -n 5 python benchmark/speed_offpolicy.py --algorithm sac --rounds 3 --threads 1

Matched workload (every system): actor and twin critics MLP(256, 256) ReLU, batch 256, one
critic update per env step, uniform random actions for the first 5,000 steps, a replay of
1e6, tau 0.005, gamma 0.99.
- td3: Adam 1e-3, an actor + target update every second critic update (delay 2), target
  noise 0.2 clipped to 0.5, exploration noise 0.1.
- sac: Adam 3e-4, alpha fixed at 0.2, an actor and a target update with every critic one,
  actions sampled from the squashed Gaussian.
Speed = env steps per second over the steady-state window 5,500 -> 7,000 env steps (acting,
storing, sampling and updates included), of wall-clock time and of the process's own CPU
time (robust to other jobs on a shared machine; with one thread the two agree on an idle
one). Each system runs in a fresh process, systems are interleaved (A B C A B C ...) and the
medians over rounds are reported with their ratios.

Systems:
- tonic_trl: `agents.TD3` / `agents.SAC` in `tonic_trl.Trainer` on `envs.Gym("HalfCheetah-v5")`,
  with `Buffer(batch_size=256, steps_before_batches=5000)`: the same updates per env step,
  done in Tonic's bursts (50 steps collected with fixed weights, then 50 updates).
- sb3: Stable-Baselines3 with train_freq 1, gradient_steps 1, net_arch [256, 256].
- hand: a CleanRL-style loop (two critic modules, one default Adam over both, Polyak by
  parameter loop, raw gymnasium, preallocated tensor replay, an update after every step).
- hand-fused (sac): the same with the critics as one batched module (one baddbmm per
  layer), Adam(fused=True) and a foreach-lerp Polyak update.
- hand-manual (td3): `ManualTD3`, the hand loop with every gradient written out (no
  autograd, modules or optimizer objects; stacked critics, the fused Adam kernel, a foreach
  lerp): an estimate of the fastest eager PyTorch TD3 on a CPU.
- tonic_default (td3): tonic_trl's TD3 with Tonic's own batch of 100; not the same FLOPs,
  reported for reference.
- tonic_trl-no-normalizer (td3): tonic_trl's TD3 without its observation normalizer, the
  same maths as SB3's and the hand loops'.
- tonic_trl-list-critics (sac): tonic_trl's SAC with its twin critics as a plain list of two
  ValueOperators (two addmm per layer) instead of the stacked `models.Ensemble` (one baddbmm
  per layer); the same initial weights (`list_critics`).
- tonic_trl-other (with `--other PATH`): the tonic_trl system run from another checkout,
  e.g. an older commit's (`git worktree add /tmp/520db25 520db25`), for paired before/after
  ratios.
- tonic_trl-fast-off, tonic_trl-without-calls, tonic_trl-without-adam: the tonic_trl system
  with the fast layer off (`TONIC_TRL_FAST=0`), or without one of its tricks
  (`TONIC_TRL_FAST_WITHOUT=calls` / `adam`), for the A/B of what the layer and each trick buy.
  The per-round CPU-time ratios of each tonic_trl variant to tonic_trl are printed after the table.
"""

import argparse
import copy
import functools
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

import torch
from torch import nn

WARMUP, START, END = 5000, 5500, 7000
BATCH, SIZE, TAU, GAMMA, ALPHA = 256, int(1e6), 0.005, 0.99, 0.2
LEARNING_RATE = {"td3": 1e-3, "sac": 3e-4}


class Clock:
    """(env steps, wall-clock, CPU time) at the window's marks."""

    def __init__(self):
        self.marks = {}

    def __call__(self, steps):
        for mark in (START, END):
            if steps >= mark and mark not in self.marks:
                self.marks[mark] = (steps, time.perf_counter(), time.process_time())

    def rates(self):
        (start_steps, start_wall, start_cpu), (end_steps, end_wall, end_cpu) = self.marks[START], self.marks[END]
        steps = end_steps - start_steps
        return {"wall": steps / (end_wall - start_wall), "cpu": steps / (end_cpu - start_cpu)}


def td3_model(normalize=True, hidden=256):
    """`agents.TD3`'s default model with hidden layers of `hidden` units and, unless
    `normalize`, no observation normalizer (SB3 and the hand loops have none)."""
    from tonic_trl.agents import td3
    return functools.partial(td3.default_model, sizes=(hidden, hidden), normalize=normalize)


def list_critics(model):
    """`model` with its stacked critic (a ValueOperator over a `models.Ensemble`) replaced by a
    plain list of ValueOperators, one per member, with the members' weights (the same initial
    values) and the shared normalizer; the agent then evaluates each critic on its own."""
    from torch import nn
    from torchrl.modules import ValueOperator

    operator = model.critic
    critics = []
    for index in range(operator.module.size):
        network = copy.deepcopy(operator.module.network)  # deepcopy keeps the shared normalizer shared
        for name, module in list(network.named_modules()):
            if type(module).__name__ == "StackedLinear":  # (also in a renamed copy of the package)
                linear = nn.utils.skip_init(nn.Linear, *module.weight.shape[1:])  # no draws: the RNG as stacked
                with torch.no_grad():
                    linear.weight.copy_(module.weight[index].t()), linear.bias.copy_(module.bias[index, 0])
                parent, _, child = name.rpartition(".")
                setattr(network.get_submodule(parent) if parent else network, child, linear)
        critics.append(ValueOperator(network, in_keys=list(operator.in_keys)))
    model.critic = nn.ModuleList(critics)
    return model


def sac_list_model(observation_size, action_size):
    """SAC's default model with its twin critics as a plain list (`list_critics`)."""
    from tonic_trl.agents import sac
    return list_critics(sac.default_model(observation_size, action_size))


def tonic_trl_system(algorithm, batch_size=BATCH, normalize=True, device="cpu", compile=False, critics="stacked"):
    from tonic_trl import Trainer, agents, explorations, replays, seeding
    from tonic_trl.envs import Gym

    env = Gym("HalfCheetah-v5")
    env.set_seed(0)
    replay = replays.Buffer(size=SIZE, batch_size=batch_size, steps_before_batches=WARMUP, checkpoint=False)
    # The options only when asked for, so that a checkout from before them runs too (tonic_trl-other).
    options = {key: value for key, value in (("device", device), ("compile", compile))
               if value != {"device": "cpu", "compile": False}[key]}
    if algorithm == "td3":
        agent = agents.TD3(model=td3_model(normalize), replay=replay, **options,
                           exploration=explorations.NormalActionNoise(start_steps=WARMUP))
    else:
        if critics == "list":
            options["model"] = sac_list_model
        agent = agents.SAC(replay=replay, exploration=explorations.NoActionNoise(start_steps=WARMUP), **options)
    torch.manual_seed(0)
    agent.initialize(env.observation_spec, env.action_spec, seed=seeding.agent_seed(0))
    trainer = Trainer(steps=END, epoch_steps=int(1e9), save_steps=int(1e9), test_episodes=0, show_progress=False)
    clock = Clock()
    trainer.register_hook("after_update", lambda trainer, **_: clock(trainer.steps))
    with tempfile.TemporaryDirectory() as path:
        trainer.initialize(agent, env, None, None, path)
        trainer.run()
    env.close()
    return clock.rates()


def sb3_system(algorithm, device="cpu"):
    import gymnasium
    import numpy as np
    import stable_baselines3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise

    clock = Clock()

    class Callback(BaseCallback):
        def _on_step(self):
            clock(self.num_timesteps)
            return True

    env = gymnasium.make("HalfCheetah-v5")
    common = dict(learning_rate=LEARNING_RATE[algorithm], buffer_size=SIZE, learning_starts=WARMUP, batch_size=BATCH,
                  tau=TAU, gamma=GAMMA, train_freq=1, gradient_steps=1, policy_kwargs=dict(net_arch=[256, 256]),
                  seed=0, device=device, verbose=0)
    if algorithm == "td3":
        size = env.action_space.shape[0]
        model = stable_baselines3.TD3("MlpPolicy", env, policy_delay=2, target_policy_noise=0.2, target_noise_clip=0.5,
                                      action_noise=NormalActionNoise(np.zeros(size), 0.1 * np.ones(size)), **common)
    else:
        model = stable_baselines3.SAC("MlpPolicy", env, ent_coef=ALPHA, **common)
    model.learn(total_timesteps=END, callback=Callback())
    return clock.rates()


# ---------------------------------------------------------------------------
# Hand-written pure torch


def mlp(in_size, out_size, hidden=256):
    return nn.Sequential(nn.Linear(in_size, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                         nn.Linear(hidden, out_size))


class TwoCritics(nn.Module):
    def __init__(self, in_size):
        super().__init__()
        self.q1, self.q2 = mlp(in_size, 1), mlp(in_size, 1)

    def forward(self, observations, actions):
        x = torch.cat([observations, actions], -1)
        return torch.stack([self.q1(x)[..., 0], self.q2(x)[..., 0]])  # [2, B]


class FusedCritics(nn.Module):
    """Two critics MLP(256, 256) as one batched module: weights [2, in, out], one baddbmm per layer."""

    def __init__(self, in_size):
        super().__init__()
        members = [mlp(in_size, 1), mlp(in_size, 1)]  # each with PyTorch's default init
        self.weights = nn.ParameterList([nn.Parameter(torch.stack([m[i].weight.detach().t() for m in members]))
                                         for i in (0, 2, 4)])
        self.biases = nn.ParameterList([nn.Parameter(torch.stack([m[i].bias.detach()[None] for m in members]))
                                        for i in (0, 2, 4)])

    def forward(self, observations, actions):
        x = torch.cat([observations, actions], -1).expand(2, -1, -1)
        for index, (weight, bias) in enumerate(zip(self.weights, self.biases)):
            x = torch.baddbmm(bias, x, weight)
            if index < 2:
                x = torch.relu(x)
        return x[..., 0]  # [2, B]


def polyak(online, target, fused):
    with torch.no_grad():
        if fused:
            torch._foreach_lerp_(list(target.parameters()), list(online.parameters()), TAU)
        else:
            for parameter, target_parameter in zip(online.parameters(), target.parameters()):
                target_parameter.data.copy_(TAU * parameter.data + (1 - TAU) * target_parameter.data)


def td3_learner(observation_size, action_size):
    """(act(observation) -> action, update(step, batch)) of CleanRL's td3_continuous_action.py."""
    actor = nn.Sequential(mlp(observation_size, action_size), nn.Tanh())
    critics = TwoCritics(observation_size + action_size)
    target_actor, target_critics = copy.deepcopy(actor), copy.deepcopy(critics)
    critic_optimizer = torch.optim.Adam(critics.parameters(), lr=LEARNING_RATE["td3"])
    actor_optimizer = torch.optim.Adam(actor.parameters(), lr=LEARNING_RATE["td3"])

    def act(observation):
        action = actor(observation)
        return (action + 0.1 * torch.randn_like(action)).clamp(-1, 1)

    def update(step, observations, actions, rewards, next_observations, terminals):
        with torch.no_grad():
            noise = (torch.randn_like(actions) * 0.2).clamp(-0.5, 0.5)
            next_actions = (target_actor(next_observations) + noise).clamp(-1, 1)
            y = rewards + (1 - terminals) * GAMMA * target_critics(next_observations, next_actions).min(0).values
        critic_loss = ((critics(observations, actions) - y) ** 2).mean(-1).sum()
        critic_optimizer.zero_grad()
        critic_loss.backward()
        critic_optimizer.step()
        if step % 2 == 0:
            actor_loss = -critics.q1(torch.cat([observations, actor(observations)], -1)).mean()  # critic 1 only
            actor_optimizer.zero_grad()
            actor_loss.backward()
            actor_optimizer.step()
            polyak(actor, target_actor, fused=False)
            polyak(critics, target_critics, fused=False)

    return act, update


class ManualTD3:
    """TD3 with every gradient written out by hand (no autograd, no modules, no optimizer
    objects): the twin critics stacked ([2, in, out], one bmm per layer and pass), the
    fused Adam kernel called directly, one foreach lerp for the targets. The same maths
    as td3_learner; an estimate of the fastest eager PyTorch TD3 update on a CPU."""

    def __init__(self, observation_size, action_size, hidden=256):
        actor = mlp(observation_size, action_size, hidden)
        critics = [mlp(observation_size + action_size, 1, hidden) for _ in range(2)]
        self.actor = [tensor.detach().clone() for layer in actor[::2] for tensor in (layer.weight.t(), layer.bias)]
        self.critic = [torch.stack([tensor(critic[index]) for critic in critics]).clone() for index in (0, 2, 4)
                       for tensor in (lambda layer: layer.weight.detach().t(), lambda layer: layer.bias.detach()[None])]
        self.target_actor, self.target_critic = [t.clone() for t in self.actor], [t.clone() for t in self.critic]
        self.adam = {id(group): ([torch.zeros_like(t) for t in group], [torch.zeros_like(t) for t in group],
                                 [torch.zeros(()) for _ in group]) for group in (self.actor, self.critic)}
        self.observation_size = observation_size

    @staticmethod
    def actor_forward(parameters, observations):
        w1, b1, w2, b2, w3, b3 = parameters
        h1 = torch.addmm(b1, observations, w1).relu_()
        h2 = torch.addmm(b2, h1, w2).relu_()
        return torch.tanh(torch.addmm(b3, h2, w3)), h1, h2

    @staticmethod
    def critic_forward(parameters, inputs):
        w1, b1, w2, b2, w3, b3 = parameters
        inputs = inputs.expand(w1.shape[0], *inputs.shape)
        h1 = torch.baddbmm(b1, inputs, w1).relu_()
        h2 = torch.baddbmm(b2, h1, w2).relu_()
        return torch.baddbmm(b3, h2, w3), inputs, h1, h2

    @staticmethod
    def critic_backward(parameters, outputs_grad, inputs, h1, h2, weights=True):
        """Weight gradients (if `weights`) and the gradient of the first layer's input."""
        w1, _, w2, _, w3, _ = parameters
        h2_grad = torch.bmm(outputs_grad, w3.transpose(1, 2)).mul_(h2 > 0)
        h1_grad = torch.bmm(h2_grad, w2.transpose(1, 2)).mul_(h1 > 0)
        if not weights:
            return torch.bmm(h1_grad, w1.transpose(1, 2))
        return [torch.bmm(inputs.transpose(1, 2), h1_grad), h1_grad.sum(1, keepdim=True),
                torch.bmm(h1.transpose(1, 2), h2_grad), h2_grad.sum(1, keepdim=True),
                torch.bmm(h2.transpose(1, 2), outputs_grad), outputs_grad.sum(1, keepdim=True)]

    def step_adam(self, parameters, grads):
        exp_avgs, exp_avg_sqs, steps = self.adam[id(parameters)]
        torch._foreach_add_(steps, 1)
        torch._fused_adam_(parameters, grads, exp_avgs, exp_avg_sqs, [], steps, lr=LEARNING_RATE["td3"], beta1=0.9,
                           beta2=0.999, weight_decay=0.0, eps=1e-8, amsgrad=False, maximize=False, grad_scale=None,
                           found_inf=None)

    @torch.no_grad()
    def targets(self, rewards, next_observations, terminals):
        next_actions = self.actor_forward(self.target_actor, next_observations)[0]
        noise = (torch.randn_like(next_actions) * 0.2).clamp(-0.5, 0.5)
        next_actions = (next_actions + noise).clamp(-1, 1)
        next_values = self.critic_forward(self.target_critic, torch.cat([next_observations, next_actions], -1))[0]
        return rewards + (1 - terminals) * GAMMA * next_values[..., 0].min(0).values

    @torch.no_grad()  # in-place steps, also on leaves that require grad (AutogradTD3)
    def update(self, batch, actor_step):
        """A critic step on batch = (observations, actions, rewards, next_observations,
        terminals); with `actor_step`, an actor step and the Polyak update too."""
        with torch.enable_grad():
            critic_gradients = self.critic_gradients(*batch)
        self.step_adam(self.critic, list(critic_gradients))
        if actor_step:
            with torch.enable_grad():
                actor_gradients = self.actor_gradients(batch[0])
            self.step_adam(self.actor, list(actor_gradients))
            torch._foreach_lerp_(self.target_actor + self.target_critic, self.actor + self.critic, TAU)

    def critic_gradients(self, observations, actions, rewards, next_observations, terminals):
        y = self.targets(rewards, next_observations, terminals)
        values, inputs, h1, h2 = self.critic_forward(self.critic, torch.cat([observations, actions], -1))
        outputs_grad = (values[..., 0] - y).mul_(2 / y.shape[0]).unsqueeze(-1)  # of sum_n mean_b (q_n - y)^2
        return self.critic_backward(self.critic, outputs_grad, inputs, h1, h2)

    def actor_gradients(self, observations):
        _, _, w2, _, w3, _ = self.actor
        actions, h1, h2 = self.actor_forward(self.actor, observations)
        critic = [tensor[:1] for tensor in self.critic]  # critic 1
        values, inputs, c1, c2 = self.critic_forward(critic, torch.cat([observations, actions], -1))
        inputs_grad = self.critic_backward(critic, torch.full_like(values, -1 / values.shape[1]), inputs, c1, c2,
                                           weights=False)
        pre_grad = inputs_grad[0, :, self.observation_size:] * (1 - actions * actions)  # through the tanh
        h2_grad = torch.mm(pre_grad, w3.t()).mul_(h2 > 0)
        h1_grad = torch.mm(h2_grad, w2.t()).mul_(h1 > 0)
        return [torch.mm(observations.t(), h1_grad), h1_grad.sum(0), torch.mm(h1.t(), h2_grad), h2_grad.sum(0),
                torch.mm(h2.t(), pre_grad), pre_grad.sum(0)]


def td3_manual_learner(observation_size, action_size):
    """(act, update) of ManualTD3, the same schedule as td3_learner."""
    td3 = ManualTD3(observation_size, action_size)

    def act(observation):
        action = td3.actor_forward(td3.actor, observation[None])[0][0]
        return (action + 0.1 * torch.randn_like(action)).clamp(-1, 1)

    def update(step, *batch):
        td3.update(batch, actor_step=step % 2 == 0)

    return act, update


def sac_learner(observation_size, action_size, fused=False):
    """(act, update) of a CleanRL-style SAC with a fixed alpha and Tonic's squashed Gaussian."""
    actor = mlp(observation_size, 2 * action_size)
    critics = (FusedCritics if fused else TwoCritics)(observation_size + action_size)
    target = copy.deepcopy(critics).requires_grad_(False)
    actor_optimizer = torch.optim.Adam(actor.parameters(), lr=LEARNING_RATE["sac"], fused=fused or None)
    critic_optimizer = torch.optim.Adam(critics.parameters(), lr=LEARNING_RATE["sac"], fused=fused or None)

    def sample(observations):
        loc, scale = actor(observations).chunk(2, -1)
        scale = nn.functional.softplus(scale).clamp(1e-4, 1)
        noise = torch.randn_like(loc)
        action = torch.tanh(loc + scale * noise)
        log_prob = (-0.5 * noise ** 2 - scale.log() - 0.9189385 - torch.log(1 - action ** 2 + 1e-6)).sum(-1)
        return action, log_prob

    def update(step, observations, actions, rewards, next_observations, terminals):
        with torch.no_grad():
            next_actions, next_log_prob = sample(next_observations)
            next_values = target(next_observations, next_actions).min(0).values - ALPHA * next_log_prob
            y = rewards + GAMMA * (1 - terminals) * next_values
        critic_loss = ((critics(observations, actions) - y) ** 2).mean(-1).sum()
        critic_optimizer.zero_grad()
        critic_loss.backward()
        critic_optimizer.step()
        new_actions, log_prob = sample(observations)
        actor_loss = (ALPHA * log_prob - critics(observations, new_actions).min(0).values).mean()
        actor_optimizer.zero_grad()
        actor_loss.backward()
        actor_optimizer.step()
        polyak(critics, target, fused)

    return (lambda observation: sample(observation)[0]), update


def hand_system(learner, device="cpu"):
    """The learner's updates after every env step, on a raw gymnasium env and a preallocated
    replay; the learner, the replay and the sampled indices on `device` (the default device
    while it runs), the env's observation crossing to it and the action back every step."""
    with torch.device(device):
        return _hand_loop(learner)


def _hand_loop(learner):
    import gymnasium
    import numpy as np

    torch.manual_seed(0)
    env = gymnasium.make("HalfCheetah-v5")
    observation_size, action_size = env.observation_space.shape[0], env.action_space.shape[0]
    act, update = learner(observation_size, action_size)
    observations, next_observations = torch.zeros(SIZE, observation_size), torch.zeros(SIZE, observation_size)
    actions, rewards, terminals = torch.zeros(SIZE, action_size), torch.zeros(SIZE), torch.zeros(SIZE)
    observation, _ = env.reset(seed=0)
    clock = Clock()
    for step in range(END):
        if step < WARMUP:
            action = np.random.uniform(-1, 1, action_size).astype(np.float32)
        else:
            with torch.no_grad():
                action = act(torch.as_tensor(observation, dtype=torch.float32)).cpu().numpy()
        next_observation, reward, terminated, truncated, _ = env.step(action)
        observations[step], actions[step] = torch.as_tensor(observation), torch.as_tensor(action)
        next_observations[step] = torch.as_tensor(next_observation)  # the true final one at a timeout
        rewards[step], terminals[step] = float(reward), float(terminated)
        observation = env.reset()[0] if terminated or truncated else next_observation
        if step + 1 > WARMUP:
            index = torch.randint(step + 1, (BATCH,))
            update(step, observations[index], actions[index], rewards[index], next_observations[index],
                   terminals[index])
        clock(step + 1)
    return clock.rates()


SYSTEMS = {
    "td3": {"tonic_trl": lambda: tonic_trl_system("td3"), "sb3": lambda: sb3_system("td3"),
            "hand": lambda: hand_system(td3_learner), "hand-manual": lambda: hand_system(td3_manual_learner),
            "tonic_default": lambda: tonic_trl_system("td3", batch_size=100),
            "tonic_trl-no-normalizer": lambda: tonic_trl_system("td3", normalize=False)},
    "sac": {"tonic_trl": lambda: tonic_trl_system("sac"), "sb3": lambda: sb3_system("sac"),
            "tonic_trl-list-critics": lambda: tonic_trl_system("sac", critics="list"),
            "hand": lambda: hand_system(sac_learner),
            "hand-fused": lambda: hand_system(functools.partial(sac_learner, fused=True))},
}


LAYER = {"tonic_trl-fast-off": {"TONIC_TRL_FAST": "0"},  # the tonic_trl system, the fast layer off or in part
         "tonic_trl-without-calls": {"TONIC_TRL_FAST_WITHOUT": "calls"},
         "tonic_trl-without-adam": {"TONIC_TRL_FAST_WITHOUT": "adam"}}


def measure(algorithm, system, threads, other=None, window=None):
    """One system in a fresh process with `threads` threads; returns its rates. "tonic_trl-other"
    is the tonic_trl system with `other` first on PYTHONPATH (e.g. an older checkout); the
    `LAYER` systems are the tonic_trl system with their environment variables."""
    environment = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    environment.pop("TONIC_TRL_FAST", None), environment.pop("TONIC_TRL_FAST_WITHOUT", None)
    if system == "tonic_trl-other":  # the rest of PYTHONPATH stays (e.g. pinned simulator versions)
        system = "tonic_trl"
        environment["PYTHONPATH"] = os.pathsep.join([other, *filter(None, [environment.get("PYTHONPATH")])])
    elif system in LAYER:
        environment.update(LAYER[system])
        system = "tonic_trl"
    window = [] if window is None else ["--window", window]
    output = subprocess.run([sys.executable, __file__, "--algorithm", algorithm, "--child", system,
                             "--threads", str(threads), *window], env=environment, capture_output=True, text=True,
                            check=True)
    return json.loads(output.stdout.strip().splitlines()[-1])


def table(results, threads, rounds):
    medians = {kind: {system: statistics.median(value[kind] for value in values) for system, values in results.items()}
               for kind in ("wall", "cpu")}
    others = [other for other in ("sb3", "hand", "hand-fused") if other in results]
    header = "| system | " + " | ".join(f"{kind} | " + " | ".join(f"vs {other}" for other in others)
                                         for kind in ("steps/s (wall)", "steps per CPU s")) + " | rounds (wall / CPU) |"
    lines = [f"threads {threads}, {rounds} rounds, window {START}->{END} env steps, medians", "", header,
             "|---" * (2 + 2 * (1 + len(others))) + "|"]
    for system in results:
        cells = []
        for kind in ("wall", "cpu"):
            cells.append(f"{medians[kind][system]:.1f}")
            cells += [f"{medians[kind][system] / medians[kind][other]:.2f}" for other in others]
        rounds_cell = ", ".join(f"{value['wall']:.0f}/{value['cpu']:.0f}" for value in results[system])
        lines.append(f"| {system} | " + " | ".join(cells) + f" | {rounds_cell} |")
    if "sb3" in results:  # paired within each round, so drifts of the machine's speed cancel
        lines += ["", "Per-round ratios to sb3 (wall-clock; median [min, max]):"]
        for system in results:
            ratios = sorted(mine["wall"] / theirs["wall"] for mine, theirs in zip(results[system], results["sb3"]))
            lines.append(f"- {system}: {statistics.median(ratios):.2f} [{ratios[0]:.2f}, {ratios[-1]:.2f}]")
    variants = [system for system in results if system.startswith("tonic_trl-") and "tonic_trl" in results]
    if variants:  # paired within each round
        lines += ["", "Per-round ratios to tonic_trl, steps per CPU second (wall-clock in brackets):"]
        for system in variants:
            rounds = ", ".join(f"{mine['cpu'] / base['cpu']:.3f} ({mine['wall'] / base['wall']:.3f})"
                               for mine, base in zip(results[system], results["tonic_trl"]))
            lines.append(f"- {system}: {rounds}")
    return "\n".join(lines)


def main():
    global START, END
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algorithm", choices=SYSTEMS, default="td3")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--systems", help="comma-separated, default: all of the algorithm's")
    parser.add_argument("--other", help="a tonic_trl checkout to run as the system tonic_trl-other")
    parser.add_argument("--window", help=f"START,END: the env steps measured (default {START},{END}; "
                                         f"updates start at {WARMUP})")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.window:
        START, END = (int(step) for step in args.window.split(","))
        if not WARMUP < START < END:
            parser.error(f"--window must be START,END with {WARMUP} < START < END")
    if args.child:
        torch.set_num_threads(args.threads)
        print(json.dumps(SYSTEMS[args.algorithm][args.child]()))
        return
    systems = args.systems.split(",") if args.systems else list(SYSTEMS[args.algorithm])
    known = list(SYSTEMS[args.algorithm]) + list(LAYER) + (["tonic_trl-other"] if args.other else [])
    unknown = [system for system in systems if system not in known]
    if unknown:
        parser.error(f"unknown {args.algorithm} system(s) {', '.join(unknown)}; "
                     f"choose from {', '.join(known)}")
    results = {system: [] for system in systems}
    for round_ in range(args.rounds):
        for system in systems:
            results[system].append(measure(args.algorithm, system, args.threads, args.other, args.window))
            print(f"round {round_ + 1} {system}: {results[system][-1]['wall']:.1f} steps/s wall-clock, "
                  f"{results[system][-1]['cpu']:.1f} per CPU second", flush=True)
    print()
    print(table(results, args.threads, args.rounds))


if __name__ == "__main__":
    main()
