"""Networks as Tonic builds them: encoder -> torso (MLP) -> head, wrapped in TensorDictModules by the agents.

The observation normalizer is shared by reference, never registered as a
submodule: TorchRL losses copy a network's parameters and buffers into their
target copies, and a copied normalizer would freeze there. Agents save the
normalizer's state themselves.
"""

from tonic_trl.models.heads import (DeterministicPolicyHead, DetachedScaleGaussianPolicyHead,
                                    DistributionalValueHead, GaussianPolicyHead, ValueHead)
from tonic_trl.models.networks import MLP, Network, ObservationActionEncoder, ObservationEncoder

__all__ = ["MLP", "Network", "ObservationEncoder", "ObservationActionEncoder", "ValueHead",
           "DistributionalValueHead", "DeterministicPolicyHead", "GaussianPolicyHead",
           "DetachedScaleGaussianPolicyHead"]

from tonic_trl.models.actor_critics import ActorCritic  # noqa: E402
from tonic_trl.models.policies import GaussianPolicy  # noqa: E402

__all__ += ["ActorCritic", "GaussianPolicy"]

from tonic_trl.models.ensemble import Ensemble, StackedLinear  # noqa: E402

__all__ += ["Ensemble", "StackedLinear"]
