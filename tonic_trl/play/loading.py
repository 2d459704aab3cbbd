"""Loading: the agent and the env from their expressions (a run's config.yaml or the flags), as
train builds them, and the checkpoint's weights, with what does not fit named when they don't."""

import sys

from tonic_trl.cli import UserError, describe, evaluate, execute, make_environment, namespace
from tonic_trl.play.rendering import env_name, set_render_mode
from tonic_trl.play.runs import listing


def build(header, agent_text, environment_text, seed, render_mode=None, device="cpu"):
    """Evaluates the snippets as train does, then seeds the env and initializes the agent on
    `device` (over any device in the agent's expression: a run trained on a GPU plays anywhere)."""
    from tonic_trl import devices, seeding
    from tonic_trl.agents import Agent
    try:
        device = devices.resolve(device)
    except devices.DeviceError as error:
        raise UserError(f"--device: {error}") from None
    scope = namespace()
    execute("header", header, scope)
    env = single_env(make_environment("environment", environment_text, scope))
    try:
        if render_mode is not None:
            set_render_mode(env, render_mode)
        agent = evaluate("agent", agent_text, scope)
        if not isinstance(agent, Agent):
            raise UserError(f"--agent {agent_text!r} gave a {type(agent).__name__}, not a tonic_trl agent")
        agent.device = device
        seeding.seed_globals(seed)
        env.set_seed(seeding.test_env_seed(seed))
        try:
            agent.initialize(env.observation_spec, env.action_spec, seed=seeding.agent_seed(seed))
        except Exception as error:
            raise UserError(f"{agent.name}.initialize() failed on {env_name(env)}: {describe(error)}") from None
        if getattr(agent, "test_policy", None) is None:
            raise UserError(f"agent {agent.name} has no test_policy after initialize()")
    except BaseException:
        env.close()
        raise
    return env, agent


def single_env(env):
    """`env` (as the trainer adapts it), or for a batch of envs one env of the same kind under
    the same transforms: play runs one env."""
    from torchrl.envs import Compose, TransformedEnv
    from torchrl.envs.batched_envs import BatchedEnvBase

    from tonic_trl.envs import TonicEnv, TonicTransformedEnv
    from tonic_trl.envs.workers import Workers
    from tonic_trl.envs.wrap import unwrap
    base = env.base_env if isinstance(env, TransformedEnv) else env  # (the trainer's adaptation: one level)
    if isinstance(base, TonicEnv) and (base.batch_size.numel() != 1 or not isinstance(base.workers, Workers)):
        if base.factory is None:
            raise UserError(f"play runs one env, not a batch of {base.batch_size.numel()}: pass a single env")
        one = TonicEnv(Workers([base.factory()]), name=base.name, batched=False, factory=base.factory,
                       default_max_episode_steps=base.default_max_episode_steps,
                       observation_layout=base.observation_layout)
    elif isinstance(base, BatchedEnvBase):
        one = base.create_env_fn[0](**base.create_env_kwargs[0])
    else:
        return env
    _, transforms = unwrap(env)
    env.close(raise_if_closed=False)  # (a batch not started yet counts as closed)
    return TonicTransformedEnv(one, Compose(*transforms))


def _flatten(state, prefix=""):
    if isinstance(state, dict):
        for key, value in state.items():
            yield from _flatten(value, f"{prefix}{key}.")
    elif isinstance(state, (list, tuple)) and state and isinstance(state[0], dict):
        for index, value in enumerate(state):
            yield from _flatten(value, f"{prefix}{index}.")
    else:
        yield prefix[:-1], state


def _dims(shape):
    return "[" + ", ".join(map(str, shape)) + "]"


def _shape(value):
    return _dims(value.shape)


def state_differences(expected, saved):
    """What differs between a fresh agent's state dict and a checkpoint's: the keys whose
    tensors disagree in shape, the keys the checkpoint lacks and those it has in excess."""
    import torch
    fresh, stored = dict(_flatten(expected)), dict(_flatten(saved))
    shapes = [f"{key} is {_shape(stored[key])} in the checkpoint but {_shape(value)} here"
              for key, value in fresh.items()
              if key in stored and torch.is_tensor(value) and torch.is_tensor(stored[key])
              and value.shape != stored[key].shape]
    missing = [key for key in fresh if key not in stored]
    unexpected = [key for key in stored if key not in fresh]
    return shapes, missing, unexpected


def load_weights(agent, env, checkpoint_file, args, resolved):
    from tonic_trl import checkpoint
    try:
        state = checkpoint.load(checkpoint_file)
    except checkpoint.CheckpointError as error:
        raise UserError(str(error)) from None
    if not isinstance(state.get("agent"), dict):
        raise UserError(f"checkpoint {checkpoint_file} holds no agent state")
    try:
        expected = agent.state_dict()
    except Exception:
        expected = {}
    try:
        agent.load_state_dict(state["agent"])
    except Exception as error:
        shapes, missing, unexpected = state_differences(expected, state["agent"])
        details = shapes[:3] + ([f"{len(shapes) - 3} more tensors differ in shape"] if len(shapes) > 3 else [])
        if not shapes and missing:  # (a shape mismatch says enough; lazily built parts may differ too)
            details.append(f"missing from the checkpoint: {listing(missing, 5)}")
        if not shapes and unexpected:
            details.append(f"not in this agent: {listing(unexpected, 5)}")
        from tonic_trl.models import observation_size
        size = observation_size(env.observation_spec)  # an int, or {key: size} for a dict observation
        observation = _dims([size]) if isinstance(size, int) else "{" + ", ".join(
            f"{key}: {_dims([value])}" for key, value in size.items()) + "}"
        trained = resolved.get("test_environment") or resolved.get("environment")
        built = f"{agent.name} on {env_name(env)} " \
                f"(observation {observation}, action {_dims(env.action_spec.shape[-1:])})"
        overridden = args.agent is not None or args.environment is not None
        origin = f", the run's {resolved.get('agent')} on {trained}" if overridden and trained else ""
        message = " ".join(str(error).split())  # torch's error spans lines
        limit = 160 if shapes else 400
        message = f"{type(error).__name__}: {message[:limit]}{'...' if len(message) > limit else ''}"
        raise UserError(f"checkpoint {checkpoint_file} does not fit {built}{origin}: "
                        f"{'; '.join(details + [message])}") from None
    print(f"Loaded {checkpoint_file}", file=sys.stderr)

