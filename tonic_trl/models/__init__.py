"""Networks as Tonic builds them (encoder -> torso (MLP) -> head) inside TorchRL's modules.

The observation normalizer is shared by reference, never registered as a
submodule of the networks: target copies (deepcopy) keep the same normalizer
instead of a frozen copy. The `ActorCritic` container registers it once.
"""

from tonic_trl.models.heads import (CategoricalPolicyHead, DeterministicPolicyHead, DetachedScaleGaussianPolicyHead,
                                    DistributionalValueHead, GaussianPolicyHead, QValueHead, ValueHead)
from tonic_trl.models.networks import (MLP, Network, ObservationActionEncoder, ObservationEncoder,
                                       ObservationSpecError, flat_size, observation_keys, observation_size)

__all__ = ["MLP", "Network", "ObservationEncoder", "ObservationActionEncoder", "ObservationSpecError", "ValueHead",
           "DistributionalValueHead", "DeterministicPolicyHead", "GaussianPolicyHead",
           "DetachedScaleGaussianPolicyHead", "CategoricalPolicyHead", "QValueHead"]

from tonic_trl.models.actor_critics import ActorCritic  # noqa: E402
from tonic_trl.models.policies import (Categorical, CategoricalActor, CategoricalSampler,  # noqa: E402
                                      DeterministicActor, GaussianActor, GaussianSampler, Normal, Sampler,
                                      SamplingActor, TanhNormal)
from tonic_trl.models.q_values import DecoupledGreedyActor, GreedyActor, bin_values, value_bins  # noqa: E402

__all__ += ["ActorCritic", "DeterministicActor", "GaussianActor", "CategoricalActor", "SamplingActor", "Sampler",
            "GaussianSampler", "CategoricalSampler", "Normal",
            "TanhNormal", "Categorical", "GreedyActor", "DecoupledGreedyActor", "bin_values", "value_bins"]

from tonic_trl.models.ensemble import Ensemble, EnsembleValue, StackedLinear  # noqa: E402

__all__ += ["Ensemble", "EnsembleValue", "StackedLinear"]
