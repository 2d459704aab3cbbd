"""TorchRL's `MultiStep` postproc with Tonic's n-step targets.

TorchRL's `MultiStep` sums the rewards of up to n steps, stopping at an episode's end, and
moves ("next", ...) to the window's last step, but it leaves ("next", "done" /
"terminated" / "truncated") as they were at the window's first step. A window that reaches
a termination after k > 1 steps then keeps terminated=False, and a TD(0) target
bootstraps gamma^k Q(s_terminal) where Tonic's n-step replay has no bootstrap. `MultiStep`
here takes those flags from the window's last step too, and writes ("next", "discount") =
gamma^k (1 - terminated), `replays.Buffer`'s entry, which the losses read first.
"""

import torch
from torchrl.data.postprocs import MultiStep as TorchRLMultiStep

_LAST = "window_last_"  # a temporary copy of a flag, moved with ("next", ...) by TorchRL's gather


class MultiStep(TorchRLMultiStep):
    """`torchrl.data.postprocs.MultiStep(gamma, n_steps)` whose done flags are those of each
    window's last step, plus ("next", "discount") = gamma^k (1 - terminated), k the window's
    length ("steps_to_next_obs")."""

    def forward(self, tensordict):
        tensordict = tensordict.clone(False)
        flags = tensordict.get("next").clone(False)
        present = [key for key in self.done_keys if key in flags.keys()]
        for key in present:
            flags.set(_LAST + key, flags.get(key))
        tensordict.set("next", flags)
        output = super().forward(tensordict)
        following = output.get("next")
        for key in present:
            following.set(key, following.pop(_LAST + key))
        terminated = following.get("terminated")
        following.set("discount", output.get("gamma").reshape(terminated.shape) * (~terminated).to(torch.float32))
        return output
