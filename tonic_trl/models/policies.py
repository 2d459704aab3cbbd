"""Acting modules: what the collector runs, written as lean TensorDict modules.

A `ProbabilisticActor` over the same network costs about 3x more per env step
(distribution objects, key plumbing), which dominates on-policy collection with
64x64 networks, so the Gaussian sampler here does only what acting needs.
"""

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, exploration_type


class GaussianPolicy(TensorDictModuleBase):
    """Runs `network` (observation -> (loc, scale)) and writes "action": under
    ExplorationType.RANDOM loc + scale * N(0, 1) drawn from the module's own generator
    (saved in its state_dict), otherwise loc, as a ProbabilisticActor does.

    Actions are not clipped: the env clips them and the replay keeps the raw samples.
    Nothing else is written per step: an on-policy agent's weights and normalizer are
    fixed during collection, so it recomputes log-probs (and loc/scale) for the whole
    segment in one batched pass at update time. The network is held by reference (like
    the normalizer), so the policy's state is just its generator. `squash` (e.g.
    torch.tanh, SAC's) maps the sample or loc onto the action.
    """

    in_keys = ["observation"]
    out_keys = ["action"]

    def __init__(self, network, seed=None, squash=None):
        super().__init__()
        object.__setattr__(self, "network", network)
        self.squash = squash
        self.generator = torch.Generator()
        self.generator.manual_seed(int(seed) if seed is not None else torch.seed())

    @torch.no_grad()
    def forward(self, tensordict):
        loc, scale = self.network(tensordict.get("observation"))
        if exploration_type() == ExplorationType.RANDOM:
            loc = loc + scale * torch.randn(loc.shape, generator=self.generator)
        tensordict.set("action", loc if self.squash is None else self.squash(loc))
        return tensordict

    def get_extra_state(self):
        return {"generator": self.generator.get_state()}

    def set_extra_state(self, state):
        self.generator.set_state(state["generator"])
