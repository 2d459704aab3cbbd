"""Loss modules: one short TorchRL `LossModule` per idea, importable without the rest of tonic_trl.

Each agent issue appends its imports here."""

from tonic_trl.losses.common import ActorCriticLoss, OffPolicyLoss, OnPolicyLoss, direct_calls  # noqa: E402
from tonic_trl.losses.policy_gradient import ClippedRatioLoss, StochasticPolicyGradientLoss  # noqa: E402
from tonic_trl.losses.trpo import ConjugateGradient, TRPOLoss  # noqa: E402
from tonic_trl.losses.deterministic import DDPGLoss, TD3Loss  # noqa: E402
from tonic_trl.losses.distributional import D4PGLoss, TD4Loss, categorical_projection  # noqa: E402
from tonic_trl.losses.sac import SACLoss  # noqa: E402
from tonic_trl.losses.mpo import MPOLoss  # noqa: E402
from tonic_trl.losses.q_learning import DecQNLoss, DQNLoss  # noqa: E402
