"""Loss modules: one short TorchRL `LossModule` per idea. They import torch, TorchRL and, of
tonic_trl, only `models` (the actors and ensembles they read directly) and `devices`.

They take TorchRL's stock modules, keys (`set_keys`), target updaters (`SoftUpdate`,
`HardUpdate`), batches of any batch shape, and, where a loss and TorchRL's express the same
concept, TorchRL's constructor keywords (`action_spec`/`bounds`, `loss_function`,
`delay_actor`, `delay_qvalue`/`delay_value`, `policy_noise`/`noise_clip`, `reduction`,
`priority_key`, `num_qvalue_nets`, `alpha_init`/`fixed_alpha`/`min_alpha`/`max_alpha`,
`double_dqn`, `action_space`, `use_prioritized_weights`) and `make_value_estimator(TD0,
gamma=...)`. What differs from TorchRL's DDPGLoss, TD3Loss, SACLoss, DQNLoss, A2CLoss and
ClipPPOLoss, on purpose (TRPO, MPO, D4PG, TD4, DecQN and DrQ-v2 have no TorchRL counterpart):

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
| critics | one (N fresh copies), a list, or a `models.Ensemble`, called plainly | one module or a list, vmapped over stacked parameters | plain calls cost less (benchmark/results/speed_offpolicy.md) |
| `priority_key=` | accepted | refused (use `set_keys`) | it names the same key |
| not accepted | `separate_losses`, `deactivate_vmap`, `skip_done_states`, SAC's `value_network` (v1) | | the actor loss already sees constant critic weights; no vmap; no v1 |
| A2C/PPO/TRPO entropy bonus | `entropy_coeff=0` (None: 0) | A2CLoss/ClipPPOLoss `entropy_coeff=None`: 0.01 | Tonic's updaters have no entropy term |
| A2C/PPO/TRPO critic distance | `loss_critic_type="l2"` | "smooth_l1" | Tonic's VRegression |
| on-policy entropy (bonus and metric) | the mean over action dims of the per-dim entropy of the Gaussian under the policy (TanhNormal: the pre-tanh one), in loss_objective | the distribution's entropy (summed over dims, Monte Carlo for TanhNormal), as loss_entropy | Tonic's torch code |
| on-policy log-probs | the policy's summed over the action dims (torch's Normal), the batch's [..., A] old log-probs too | `dist.log_prob(action)` as it comes | one log-prob per sample, as Tonic's |
| a batch without advantages | a KeyError naming the key, unless `make_value_estimator(...)` was called (then TorchRL's estimator, GAE(0.99, 0.95) by default) | a default GAE(0.99, 0.95) computes them | the agents compute Tonic's lambda-returns (lambda 0.97, standardized advantages) in `replays.Segment` |
| on-policy `reduction` | "mean" or "sum" (of the loss_* terms; the metrics stay means) | also "none" | the agents step scalar losses |
| on-policy `critic_coeff` | scales loss_critic | also 0 / None: no critic loss | the agents step the critic with its own optimizer |
| PPO `clip_epsilon` | a number (`ratio_clip`) | also a (low, high) tuple | Tonic's symmetric clip |
| PPO early stop | "stop": approximate KL > `kl_threshold` (0.015) | none | Tonic's ClippedRatio stops its actor iterations there |
| on-policy keywords not accepted | `samples_mc_entropy`, `separate_losses`, `clip_value`, `advantage_norm`, `normalize_advantage_exclude_dims`, `log_explained_variance`, `functional`, `delay_actor`, `max_importance_ratio`, `device` | | no counterpart in Tonic's updaters (TypeError) |
| TRPO | `TRPOLoss` and `ConjugateGradient`; "kl" in its output | no TRPO loss | Tonic's TrustRegionPolicyGradient |
| MPO | `MPOLoss`: duals per action dim, sized by `action_size`, `action_spec`, the actor's spec or the first batch's Gaussian | no MPO loss | Tonic's MaximumAPosterioriPolicyOptimization |
| MPO's critic | ExpectedSARSA: r + d mean over 20 actions of pi' of Q'(s', a'), l2 | - | Tonic's |

"""

from tonic_trl.losses.common import ActorCriticLoss, OffPolicyLoss  # noqa: E402
from tonic_trl.losses.on_policy import OnPolicyLoss  # noqa: E402
from tonic_trl.losses.policy_gradient import ClippedRatioLoss, StochasticPolicyGradientLoss  # noqa: E402
from tonic_trl.losses.trpo import ConjugateGradient, TRPOLoss  # noqa: E402
from tonic_trl.losses.deterministic import DDPGLoss, DrQv2Loss, TD3Loss  # noqa: E402
from tonic_trl.losses.distributional import D4PGLoss, TD4Loss, categorical_projection  # noqa: E402
from tonic_trl.losses.sac import SACLoss  # noqa: E402
from tonic_trl.losses.mpo import MPOLoss  # noqa: E402
from tonic_trl.losses.q_learning import DecQNLoss, DQNLoss  # noqa: E402
from tonic_trl.losses.multistep import MultiStep  # noqa: E402
