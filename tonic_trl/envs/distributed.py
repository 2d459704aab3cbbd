"""`distribute`: one batched env of W = parallel x sequential workers."""

from torchrl.envs import ParallelEnv, SerialEnv, TransformedEnv

from tonic_trl import fast
from tonic_trl.envs.env import TonicEnv
from tonic_trl.envs.workers import ParallelWorkers, Workers
from tonic_trl.envs.wrap import TonicTransformedEnv


def distribute(builder, parallel=1, sequential=1):
    """Builds `parallel` worker processes, each stepping `sequential` envs in turn.

    `builder` is a callable that returns one env (e.g. `lambda: Gym("Hopper-v5")`).
    The result has batch size [W] and steps synchronously. tonic_trl envs are
    fused into one `TonicEnv` under a clone of the builder's transforms, so W
    workers cost one TensorDict per step; any other TorchRL env is returned as is
    for W = 1 and falls back to TorchRL's SerialEnv / ParallelEnv otherwise."""
    parallel, sequential = int(parallel), int(sequential)
    if parallel < 1 or sequential < 1:
        raise ValueError(f"parallel and sequential must be >= 1, got {parallel} and {sequential}")
    template = builder()
    base = template.base_env if isinstance(template, TransformedEnv) else template
    count = parallel * sequential
    if not isinstance(base, TonicEnv) or base.factory is None:
        if count == 1:
            return template
        template.close()
        return SerialEnv(count, builder) if parallel == 1 else ParallelEnv(count, builder)
    template.close()  # a throwaway, as in Tonic: sharing its raw env would close it with the template
    if parallel == 1:
        workers = Workers([base.factory() for _ in range(sequential)])
    else:
        workers = ParallelWorkers(base.factory, parallel, sequential)
    env = fast.lean(fast.readable(type(base)))(workers, name=base.name, factory=base.factory,
                                               default_max_episode_steps=base.default_max_episode_steps,
                                               observation_layout=base.observation_layout)
    if isinstance(template, TransformedEnv):
        env = fast.lean(TonicTransformedEnv)(env, template.transform.clone())
    return env
