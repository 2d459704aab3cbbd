"""DrQ-v2: the random shift against a hand computation (and against DrQ-v2's grid_sample form),
the encoder trained by the critic loss alone, the model's shapes, the std schedule, the losses
against hand computations, DMC pixel envs, and a CLI run (a small synthetic pixel env) with a
checkpoint, an exact resume and `play --video`."""

import importlib.util
import os

import gymnasium
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch.nn import functional

from tonic_trl import agents, models, replays
from tonic_trl.agents.drqv2 import LinearSchedule, ScheduledNormalActionNoise, default_model, random_shift
from tonic_trl.envs.pixels import build_images, image_transforms
from tonic_trl.play import main as play_main
from tonic_trl.train import main

from helpers import assert_same_checkpoints, in_tmp_path, one_thread, read_log, without_time  # noqa: F401 (fixtures)


class Dot(gymnasium.Env):
    """A dot on a black side x side RGB image, moved by the 2-d action; the reward is minus its
    distance to the centre. Renders at 4 x the size."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    render_mode = "rgb_array"

    def __init__(self, side=16):
        self.side = side
        self.observation_space = gymnasium.spaces.Box(0, 255, (side, side, 3), np.uint8)
        self.action_space = gymnasium.spaces.Box(-1, 1, (2,), np.float32)
        self.position = np.zeros(2)

    def _image(self):
        image = np.zeros((self.side, self.side, 3), np.uint8)
        row, column = self.position.astype(int)
        image[row, column] = 255
        return image

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.position = self.np_random.uniform(0, self.side - 1, 2)
        return self._image(), {}

    def step(self, action):
        self.position = np.clip(self.position + np.asarray(action), 0, self.side - 1)
        return self._image(), -float(np.abs(self.position - self.side / 2).sum()) / self.side, False, False, {}

    def render(self):
        return np.repeat(np.repeat(self._image(), 4, 0), 4, 1)

    def tonic_get_state(self):
        return {"position": self.position.tolist(), "rng": self.np_random.bit_generator.state}

    def tonic_set_state(self, state):
        self.position = np.asarray(state["position"])
        self.np_random.bit_generator.state = state["rng"]


def dot_env(limit=50):
    return build_images(Dot, "dot", image_transforms(size=None, grayscale=False), frames=3, max_episode_steps=limit)


# The random shift.
def test_random_shift_is_the_padded_image_cropped_at_the_drawn_offset():
    images = torch.randint(0, 256, (6, 9, 10, 12), dtype=torch.uint8, generator=torch.Generator().manual_seed(1))
    shifted = random_shift(images, 4, torch.Generator().manual_seed(7))
    offsets = torch.randint(0, 9, (6, 2), generator=torch.Generator().manual_seed(7))  # the same draw
    padded = functional.pad(images.float(), (4, 4, 4, 4), mode="replicate")
    expected = torch.stack([padded[i, :, row:row + 10, column:column + 12] for i, (row, column) in
                            enumerate(offsets.tolist())])
    assert shifted.dtype == torch.uint8 and shifted.shape == images.shape
    assert torch.equal(shifted.float(), expected)
    assert len(set(map(tuple, offsets.tolist()))) > 1 and not torch.equal(shifted, images)  # it does shift


def test_random_shift_equals_drqv2s_bilinear_grid_sample_at_the_same_integer_shifts():
    """Their form: grid_sample (bilinear, align_corners=False) of the padded image at the first
    h pixel centres of the padded grid, moved by 2 shift / (h + 2 pad)."""
    images = torch.randint(0, 256, (5, 3, 16, 16), dtype=torch.uint8, generator=torch.Generator().manual_seed(2))
    ours = random_shift(images, 4, torch.Generator().manual_seed(3))
    offsets = torch.randint(0, 9, (5, 2), generator=torch.Generator().manual_seed(3))  # (row, column)
    side = 16 + 8
    padded = functional.pad(images.float(), (4, 4, 4, 4), mode="replicate")
    centres = torch.linspace(-1 + 1 / side, 1 - 1 / side, side)[:16]
    rows = centres[None, :] + 2 * offsets[:, :1] / side  # [B, H]
    columns = centres[None, :] + 2 * offsets[:, 1:] / side
    grid = torch.stack([columns[:, None, :].expand(-1, 16, -1), rows[:, :, None].expand(-1, -1, 16)], -1)
    theirs = functional.grid_sample(padded, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    assert torch.allclose(ours.float(), theirs, atol=1e-3)


# The model and the encoder's gradients.
@pytest.mark.parametrize("side,convolved", [(64, 25), (84, 35)])
def test_the_default_models_shapes(side, convolved):
    model = default_model((9, side, side), 2, sizes=(32, 32))
    encoder = model.actor.module.encoder
    assert encoder.size == 32 * convolved * convolved  # 3x3 convs: stride 2 ((side - 3) // 2 + 1), then 3 of stride 1
    images = torch.randint(0, 256, (4, 9, side, side), dtype=torch.uint8)
    features = encoder(images)
    assert features.shape == (4, encoder.size)
    assert model.actor(TensorDict({"observation": images}, [4]))["action"].shape == (4, 2)
    outputs = model.critic.module(features, torch.zeros(4, 2))
    assert outputs.shape == (2, 4, 1)  # twin critics


def test_the_default_init_is_orthogonal_with_zero_biases():
    model = default_model((9, 16, 16), 2, sizes=(32, 32))
    layers = [module for module in model.modules() if isinstance(module, (torch.nn.Linear, torch.nn.Conv2d))]
    assert len(layers) == 4 + 4 + 1  # the encoder's convs, the actor's trunk, MLP and head, the critics' trunk
    for layer in layers:
        weight = layer.weight.detach().flatten(1)
        weight = weight if weight.shape[0] <= weight.shape[1] else weight.T
        gain = 2 if isinstance(layer, torch.nn.Conv2d) else 1  # sqrt(2) for ReLUs, squared
        assert torch.allclose(weight @ weight.T, gain * torch.eye(weight.shape[0]), atol=1e-4)
        assert not layer.bias.any()
    stacked = [module for module in model.critic.modules() if type(module).__name__ == "StackedLinear"]
    for layer in stacked:  # the twin critics' layers, each member orthogonal on its own
        for weight in layer.weight.detach().transpose(1, 2):
            weight = weight if weight.shape[0] <= weight.shape[1] else weight.T
            assert torch.allclose(weight @ weight.T, torch.eye(weight.shape[0]), atol=1e-4)
        assert not layer.bias.any() and not torch.equal(layer.weight[0], layer.weight[1])


def transitions(agent, count=8, side=16):
    generator = torch.Generator().manual_seed(0)
    images = lambda: torch.randint(0, 256, (count, 9, side, side), dtype=torch.uint8, generator=generator)  # noqa: E731
    return TensorDict({"observation": images(), "action": torch.rand(count, 2, generator=generator) * 2 - 1,
                       "next": {"observation": images(), "reward": torch.randn(count, 1, generator=generator),
                                "discount": torch.full((count, 1), 0.99 ** 3)}}, [count])


def test_the_encoder_is_trained_by_the_critic_loss_only():
    env = dot_env()
    agent = agents.DrQv2(model=lambda size, actions: default_model(size, actions, sizes=(32, 32)))
    agent.initialize(env.observation_spec, env.action_spec, seed=0)
    encoder, batch = agent.encoder, transitions(agent)
    before = [parameter.detach().clone() for parameter in encoder.parameters()]
    agent._critic_step(batch)
    assert all(parameter.grad is not None and parameter.grad.abs().sum() > 0 for parameter in encoder.parameters())
    assert any(not torch.equal(old, new) for old, new in zip(before, encoder.parameters()))  # stepped
    for parameter in agent.model.parameters():
        parameter.grad = None
    agent._actor_step(batch)
    assert all(parameter.grad is None for parameter in encoder.parameters())
    assert all(parameter.grad is None for parameter in agent.model.critic.parameters())
    actor_grads = [parameter.grad for parameter in agent.loss.actor_network.parameters()]
    assert all(grad is not None for grad in actor_grads) and any(grad.abs().sum() > 0 for grad in actor_grads)


def test_the_losses_against_hand_computations():
    """Critic: y = r + d min(Q1', Q2')(s', clip(mu(s') + clip(sigma e, -0.3, 0.3))), sum of the
    MSEs; actor: -mean min(Q1, Q2)(s, mu(s) + clip(sigma e', -0.3, 0.3)) (no clip reached here)."""
    env = dot_env()
    agent = agents.DrQv2(model=lambda size, actions: default_model(size, actions, sizes=(32, 32)))
    agent.initialize(env.observation_spec, env.action_spec, seed=0)
    loss, sigma = agent.loss, 0.2
    loss.target_action_noise.fill_(sigma)
    size = agent.encoder.size
    features = torch.randn(8, size)
    batch = TensorDict({"features": features, "action": torch.rand(8, 2) * 2 - 1,
                        "next": {"features": torch.randn(8, size), "reward": torch.randn(8, 1),
                                 "discount": torch.full((8, 1), 0.97)}}, [8])
    actor, critics = agent.loss.actor_network.module, agent.model.critic.module
    torch.manual_seed(5)
    critic_loss = loss.critic_loss(batch)["loss_qvalue"]
    torch.manual_seed(5)
    with torch.no_grad():
        next_actions = actor(batch["next", "features"])
        next_actions = (next_actions + (torch.randn_like(next_actions) * sigma).clamp(-0.3, 0.3)).clamp(-1, 1)
        next_values = critics(batch["next", "features"], next_actions)[..., 0].min(0)[0]
        target = batch["next", "reward"][:, 0] + 0.97 * next_values
    values = critics(features, batch["action"])[..., 0]
    assert torch.allclose(critic_loss, ((values - target) ** 2).mean(1).sum(), rtol=1e-5)
    torch.manual_seed(6)
    actor_loss = loss.actor_loss(batch)["loss_actor"]
    torch.manual_seed(6)
    actions = actor(features)
    actions = actions + (torch.randn_like(actions) * sigma).clamp(-0.3, 0.3)
    assert torch.allclose(actor_loss, -critics(features, actions)[..., 0].min(0)[0].mean(), rtol=1e-5)


# The schedule.
def test_the_scheduled_std_and_the_exploration_noise_at_a_few_steps():
    schedule = LinearSchedule(1.0, 0.1, 500_000)
    for step, std in [(0, 1.0), (100_000, 0.82), (250_000, 0.55), (500_000, 0.1), (2_000_000, 0.1)]:
        assert schedule(step) == pytest.approx(std)
    zero = TensorDictModule(lambda observation: torch.zeros(observation.shape[0], 3), ["observation"], ["action"])
    noise = ScheduledNormalActionNoise(schedule, start_steps=10).initialize(zero, 3, seed=4)
    noise.steps = 250_000
    state = noise.generator.get_state()
    actions = noise(TensorDict({"observation": torch.zeros(2, 1)}, [2]))["action"]
    expected = (0.55 * torch.randn((2, 3), generator=torch.Generator().set_state(state))).clamp(-1, 1)
    assert torch.allclose(actions, expected)


def test_an_update_sets_the_losss_std_from_the_schedule():
    env = dot_env()
    agent = agents.DrQv2(model=lambda size, actions: default_model(size, actions, sizes=(32, 32)),
                         replay=replays.FrameBuffer(frames=3, size=100, steps_before_batches=10 ** 6))
    agent.initialize(env.observation_spec, env.action_spec, seed=0)
    root = env.reset()
    root["action"] = torch.zeros(2)
    step, _ = env.step_and_maybe_reset(root)
    agent.update(step.unsqueeze(0), 300_000)
    assert agent.loss.target_action_noise.item() == pytest.approx(1.0 - 0.9 * 0.6)


# DMC from pixels.
def _rendering():
    if importlib.util.find_spec("dm_control") is None:
        return "needs dm_control"
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        from dm_control import suite
        suite.load("cartpole", "balance").physics.render(8, 8)
    except Exception as error:  # no EGL / OSMesa here
        return f"no MuJoCo rendering ({type(error).__name__})"
    return None


_NO_RENDERING = _rendering()
needs_rendering = pytest.mark.skipif(_NO_RENDERING is not None, reason=str(_NO_RENDERING))


@needs_rendering
def test_control_suite_from_pixels_gives_drqv2s_stacks_of_rendered_frames():
    from tonic_trl import envs
    env = envs.ControlSuite("cartpole-balance", from_pixels=True)
    spec = env.observation_spec["observation"]
    assert spec.shape == (9, 84, 84) and spec.dtype == torch.uint8 and env.max_episode_steps == 500
    root = env.reset()
    assert torch.equal(root["observation"][:3], root["observation"][6:])  # an episode starts with its frame repeated
    raw = env.base_env.workers.envs[0]
    time = raw.environment.physics.data.time
    root["action"] = torch.ones(1)
    step, root = env.step_and_maybe_reset(root)
    frame = torch.from_numpy(raw.environment.physics.render(84, 84, camera_id=0).copy()).permute(2, 0, 1)
    assert torch.equal(step["next", "observation"][6:], frame) and torch.equal(root["observation"][:6],
                                                                                step["observation"][3:])
    assert raw.environment.physics.data.time == pytest.approx(time + 2 * raw.environment.control_timestep())


@needs_rendering
def test_a_control_suite_pixel_env_continues_exactly_from_its_state():
    from tonic_trl import envs
    env, actions = envs.ControlSuite("cartpole-swingup", from_pixels=True), [torch.full((1,), a) for a in (0.7, -0.4)]
    env.set_seed(3)
    root = env.reset()
    root["action"] = torch.full((1,), 0.2)
    _, root = env.step_and_maybe_reset(root)
    state = env.get_state()
    runs = []
    for restored in (env, envs.ControlSuite("cartpole-swingup", from_pixels=True)):
        restored.set_state(state)
        root, steps = restored.reset(), []
        for action in actions:
            root["action"] = action
            step, root = restored.step_and_maybe_reset(root)
            steps.append(step.exclude("action"))
        runs.append(torch.stack(steps))
    assert (runs[0] == runs[1]).all() and runs[0]["next", "observation"].shape == (2, 9, 84, 84)
    assert not torch.equal(runs[0]["observation"][0], runs[0]["next", "observation"][1])  # the frames do move


@needs_rendering
def test_wrap_takes_a_dmcontrolenvs_pixels_as_its_observation_alone_or_in_a_dict():
    from torchrl.envs import DMControlEnv

    from tonic_trl import envs
    env = envs.wrap(DMControlEnv("cartpole", "balance", from_pixels=True, frame_skip=2))
    assert env.max_episode_steps == 500  # agent steps: the suite's 1000 over frame_skip
    observation = env.reset()["observation"]
    assert observation.dtype == torch.uint8 and observation.shape == (3, 240, 320)
    both = envs.wrap(DMControlEnv("cartpole", "balance", from_pixels=True), observation_keys=["pixels", "velocity"])
    observation = both.reset()["observation"]  # a dict observation: pixels and proprioception
    assert list(observation.keys()) == ["pixels", "velocity"]
    assert observation["pixels"].dtype == torch.uint8 and observation["pixels"].shape == (3, 240, 320)
    assert observation["velocity"].dtype == torch.float32 and observation["velocity"].shape == (2,)
    assert models.observation_size(both.observation_spec) == {"pixels": (3, 240, 320), "velocity": 2}


# Through the CLI.
HEADER = "from test_drqv2 import dot_env"
AGENT = ("tonic_trl.agents.DrQv2(model=lambda size, actions: tonic_trl.agents.drqv2.default_model(size, actions, "
         "sizes=(32, 32)), replay=tonic_trl.replays.FrameBuffer(frames=3, size=400, return_steps=3, "
         "batch_iterations=1, batch_size=16, steps_before_batches=40, steps_between_batches=2), "
         "exploration=tonic_trl.agents.drqv2.ScheduledNormalActionNoise("
         "tonic_trl.agents.drqv2.LinearSchedule(1.0, 0.1, 200), start_steps=40))")


def trainer(steps):
    return f"tonic_trl.Trainer(steps={steps}, epoch_steps=100, save_steps=100, test_episodes=1, show_progress=False)"


def train(steps, name):
    assert main(["--header", HEADER, "--agent", AGENT, "--environment", "dot_env()",
                 "--test_environment", "dot_env(20)", "--trainer", trainer(steps), "--name", name]) == 0
    return os.path.join("dot", name, "0")


@pytest.mark.usefixtures("in_tmp_path", "one_thread")
def test_a_cli_run_checkpoints_resumes_exactly_and_plays_a_video():
    full = train(300, "full")
    part = train(100, "part")
    assert main(["--path", part, "--trainer", trainer(300)]) == 0
    rows = read_log(full)
    assert without_time(read_log(part)) == without_time(rows) and len(rows) == 3
    assert float(rows[-1]["critic/loss"]) > 0 and rows[0]["critic/loss"] != rows[-1]["critic/loss"]
    assert_same_checkpoints(full, part)
    assert play_main(["--path", part, "--video", "dot.mp4"]) == 0
    assert os.path.getsize("dot.mp4") > 1000


@pytest.mark.parametrize("agent, error", [
    ("tonic_trl.agents.DrQv2()", "DrQv2 needs image observations (C, H, W), not of size 3"),
    ("tonic_trl.agents.atari.PPO()", "the Atari presets need image observations (C, H, W), not of size 3"),
    ("tonic_trl.agents.TD3()", None)])
def test_a_pixel_agent_on_vectors_and_a_vector_agent_on_pixels_give_one_error_line(in_tmp_path, capsys, agent, error):
    """The observation spec an agent's model cannot read is refused in one line naming it."""
    environment = "tonic_trl.envs.Gym('Pendulum-v1')" if error else "dot_env()"
    if error is None:
        error = ("image observations (9, 16, 16) need a conv encoder (models.encoders), "
                 "e.g. the Atari presets of tonic_trl.agents.atari")
    code = main(["--header", HEADER, "--agent", agent, "--environment", environment,
                 "--trainer", "tonic_trl.Trainer(steps=100)"])
    assert code == 2
    assert capsys.readouterr().err.strip().splitlines() == [f"Error: --agent {agent!r}: {error}"]
