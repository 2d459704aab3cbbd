"""Loss modules: one short TorchRL `LossModule` per idea, importable without the rest of tonic_trl.

They take TorchRL's stock modules, keys (`set_keys`), target updaters (`SoftUpdate`,
`HardUpdate`), batches of any batch shape, and, where a loss and TorchRL's express the same
concept, TorchRL's constructor keywords (`action_spec`/`bounds`, `loss_function`,
`delay_actor`, `delay_qvalue`/`delay_value`, `policy_noise`/`noise_clip`, `reduction`,
`priority_key`, `num_qvalue_nets`, `alpha_init`/`fixed_alpha`/`min_alpha`/`max_alpha`,
`double_dqn`, `action_space`, `use_prioritized_weights`) and `make_value_estimator(TD0,
gamma=...)`. What differs from TorchRL's DDPGLoss, TD3Loss, SACLoss and DQNLoss, on purpose:

| What | tonic_trl | TorchRL | Why |
| --- | --- | --- | --- |
| critic distance | "l2" (DQN: "smooth_l1") | TD3, SAC: "smooth_l1"; DQN: "l2" | Tonic's critics regress by MSE; Huber is DQN's clipped error (and SB3's) |
| SAC's alpha | fixed 0.2 (`fixed_alpha=False` or `alpha="auto"` learns it) | learned from `alpha_init=1.0` | Tonic's SAC |
| SAC's target entropy without a spec | -(action size) of the batch | an error | it needs no spec |
| DDPG's target actor | yes (`delay_actor=True`) | no | Tonic's DDPG |
| DQN | double (`double_dqn=True`) | `double_dqn=False` | the DQN agent is double DQN |
| loss keys | every critic loss is "loss_qvalue" | DDPG "loss_value", DQN "loss" | one protocol for the agents (`critic_loss`, `actor_loss`) |
| discount | the batch's ("next", "discount") first (`replays.Buffer`'s gamma^k (1 - terminated)), then gamma^k (1 - terminated) with k "steps_to_next_obs" | always its estimator's gamma^k (1 - terminated) | Tonic's replay holds its n-step discount |
| TorchRL's `MultiStep` batches | TorchRL's numbers, with a warning once; `losses.MultiStep` gives Tonic's | no bootstrap fix | MultiStep keeps ("next", "terminated") of a window's first step |
| value estimators | TD(0) only (n-step from the batch); others refused in one line | TD(0), TD(1), TD(lambda) | the off-policy targets here are one-step over the replay's n-step returns |
| target-action bounds without a spec | [-1, 1] | an error | Tonic's stack rescales actions to [-1, 1] |
| TD errors ("td_error") | abs(Q - y), the largest over critics, [*batch] | DDPG, TD3, DQN: squared; DQN [*batch, 1] | prioritized replay's priority is abs(TD error) |
| importance weights | mean over the batch of w * loss | sum(w * loss) / sum(w) | the PER paper's weighted mean (the sampler normalizes w by its max) |
| "done" key | accepted, not read | read where "terminated" is missing | a truncation bootstraps |
| critics | one (N fresh copies), a list, or a `models.Ensemble`, called plainly | one module or a list, vmapped over stacked parameters | plain calls cost less (benchmark/results/interop.md) |
| `priority_key=` | accepted | refused (use `set_keys`) | it names the same key |
| not accepted | `separate_losses`, `deactivate_vmap`, `skip_done_states`, SAC's `value_network` (v1) | | the actor loss already sees constant critic weights; no vmap; no v1 |

D4PG, TD4, DecQN and MPO have no TorchRL counterpart; the on-policy losses are in
`policy_gradient` and `trpo`.
"""

from tonic_trl.losses.common import ActorCriticLoss, OffPolicyLoss, OnPolicyLoss, direct_calls  # noqa: E402
from tonic_trl.losses.policy_gradient import ClippedRatioLoss, StochasticPolicyGradientLoss  # noqa: E402
from tonic_trl.losses.trpo import ConjugateGradient, TRPOLoss  # noqa: E402
from tonic_trl.losses.deterministic import DDPGLoss, TD3Loss  # noqa: E402
from tonic_trl.losses.distributional import D4PGLoss, TD4Loss, categorical_projection  # noqa: E402
from tonic_trl.losses.sac import SACLoss  # noqa: E402
from tonic_trl.losses.mpo import MPOLoss  # noqa: E402
from tonic_trl.losses.q_learning import DecQNLoss, DQNLoss  # noqa: E402
from tonic_trl.losses.multistep import MultiStep  # noqa: E402
