"""TRPO: the surrogate loss and KL constraint (`TRPOLoss`), and the natural-gradient step
with conjugate gradient and backtracking (`ConjugateGradient`), as in Tonic's
TrustRegionPolicyGradient updater. TorchRL has no TRPO loss.

The KL reduction over action dims is a choice (`kl_reduction`):
- "mean" (the default) averages the per-dim KL over the batch *and* the action dims,
  as Tonic's torch code does (v0.3, the version we reproduce);
- "sum" sums it over the action dims before the batch mean, as Tonic's TensorFlow code
  (a multivariate diagonal normal) and so the published benchmark did.
For action_dim = D the "mean" trust region is about D times looser; for D = 1 both agree.
For a categorical policy (discrete actions) the KL is that of the categoricals, pi_old
rebuilt from the "logits" stored with the segment; both reductions agree.
"""

from dataclasses import dataclass

import torch
from tensordict import TensorDict
from tensordict.utils import NestedKey

from tonic_trl import devices
from tonic_trl.losses.on_policy import OnPolicyLoss
from tonic_trl.losses.reading import categorical, categorical_class, distribution, gaussian, policy_parameters


def importance_weighted_objective(ratio, advantage, reduce=torch.mean):
    """-mean(r A) (or, `reduce`, minus the sum), r = pi(a|s) / pi_old(a|s): the surrogate whose
    gradient at pi = pi_old is the policy gradient's."""
    return -reduce(ratio * advantage)


def categorical_kl(policy, old):
    """KL(policy || old) of two categoricals, computed as torch.distributions.kl_divergence
    does (inf where old has probability 0, 0 where policy has), with torch.where instead of
    its boolean-mask assignments, which read the mask on the host on a GPU."""
    terms = policy.probs * (policy.logits - old.logits)
    terms = torch.where((old.probs == 0).expand_as(terms), torch.inf, terms)
    return torch.where((policy.probs == 0).expand_as(terms), 0.0, terms).sum(-1)


class TRPOLoss(OnPolicyLoss):
    """Actor loss_objective = -mean(exp(log pi - log pi_old) A), and `kl(tensordict)`:
    KL(pi || pi_old) of the Gaussians under the policies (for a tanh-squashed one, the same as
    of the squashed ones), pi_old rebuilt from the "loc" and "scale" stored with the segment;
    of a categorical actor's categoricals, from the stored "logits". `record_old_policy` stores
    them (a stock ProbabilisticActor's module writes them too, as its distribution's inputs);
    `forward` reports that KL as "kl". The critic is Tonic's VRegression and the other keywords
    are `OnPolicyLoss`'s."""

    @dataclass
    class _AcceptedKeys(OnPolicyLoss._AcceptedKeys):
        loc: NestedKey = "loc"
        scale: NestedKey = "scale"
        logits: NestedKey = "logits"

    default_keys = _AcceptedKeys

    def __init__(self, actor_network, critic_network, entropy_coeff=0.0, kl_reduction="mean", **options):
        super().__init__(actor_network, critic_network, entropy_coeff, **options)
        if kl_reduction not in ("mean", "sum"):
            raise ValueError(f"kl_reduction must be 'mean' or 'sum', not {kl_reduction!r}")
        self.kl_reduction = kl_reduction

    @property
    def in_keys(self):
        keys = self.tensor_keys
        return [*super().in_keys, *((keys.logits,) if self._categorical() else (keys.loc, keys.scale))]

    def _categorical(self):
        """Whether the actor's distribution is categorical (read from its class, no forward)."""
        return any(categorical_class(getattr(module, "distribution_class", None))
                   for module in self.actor_network.modules())

    def forward(self, tensordict):
        output = super().forward(tensordict)
        output["kl"] = self.kl(tensordict).detach()
        return output

    def actor_loss(self, tensordict):
        policy, log_prob, old_log_prob = self.log_probs(tensordict)
        ratio = torch.exp(log_prob - old_log_prob)
        return {"loss_objective": self.with_entropy_bonus(
            importance_weighted_objective(ratio, self.advantages(tensordict, log_prob.shape), self._reduce), policy)}

    @torch.no_grad()
    def record_old_policy(self, tensordict):
        """Also stores pi_old's parameters, from which `kl` rebuilds it."""
        policy = super().record_old_policy(tensordict)
        for name, value in policy_parameters(policy).items():
            tensordict.set(getattr(self.tensor_keys, name), value)
        return policy

    def kl(self, tensordict):
        keys = self.tensor_keys
        policy = distribution(self.actor_network, tensordict)
        if categorical(policy):
            old = torch.distributions.Categorical(logits=self.batch_entry(tensordict, keys.logits), validate_args=False)
            return categorical_kl(policy, old).mean()
        new = gaussian(policy)
        loc, scale = self.batch_entry(tensordict, keys.loc), self.batch_entry(tensordict, keys.scale)
        old = torch.distributions.Normal(loc, scale, validate_args=False)
        kl = torch.distributions.kl_divergence(new, old)
        return kl.mean() if self.kl_reduction == "mean" else kl.sum(-1).mean()


def _flat(tensors):
    return torch.cat([tensor.reshape(-1) for tensor in tensors])


class ConjugateGradient:
    """Tonic's natural-gradient step on `parameters` (the actor's):
    1. g = d loss / d theta; with g = 0 there is no step (loss, kl and steps reported as 0);
    2. x ~ (H + damping I)^-1 g by `conjugate_gradient_steps` of conjugate gradient, H the
       Hessian of the KL at theta_0 (Fisher-vector products by double back-prop);
    3. alpha = sqrt(2 * constraint_threshold / (x^T (H + damping I) x + 1e-8));
    4. candidates theta_0 - alpha * backtrack_coefficient^i * x, i = 0..backtrack_steps-1:
       the first with KL <= constraint_threshold and loss <= the starting loss is kept
       (backtrack_steps = i + 1); if none is, theta_0 is restored (backtrack_steps + 1).

    Tonic rebuilt the KL graph for each Fisher-vector product; at the fixed theta_0 every
    product uses the same graph, so it is built once and reused (same numbers, fewer
    forward passes). Stateless apart from its parameters.

    Host reads (on a GPU, each waits for the device): one for the g = 0 test and one per
    line-search candidate tried (usually one), per segment. With `on_device` (None: when the
    parameters are on CUDA) there are none: every candidate and theta_0 are evaluated
    (`backtrack_steps + 1` evaluations instead of the usual one) and torch.where keeps the
    first accepted candidate, theta_0 when none is, and no step when g = 0: the same
    parameters and metrics as the host-read search.
    """

    def __init__(self, parameters, conjugate_gradient_steps=10, damping_coefficient=0.1,
                 constraint_threshold=0.01, backtrack_steps=10, backtrack_coefficient=0.8, on_device=None):
        self.parameters = [parameter for parameter in parameters if parameter.requires_grad]
        self.on_device = on_device
        self.conjugate_gradient_steps = conjugate_gradient_steps
        self.damping_coefficient = damping_coefficient
        self.constraint_threshold = constraint_threshold
        self.backtrack_steps, self.backtrack_coefficient = backtrack_steps, backtrack_coefficient

    def step(self, loss_module, tensordict):
        """One TRPO step of `loss_module` (a TRPOLoss) on `tensordict`; returns its metrics
        "loss", "kl" (at the kept parameters) and "backtrack_steps"."""
        parameters = self.parameters
        on_device = devices.on_device(self.on_device, parameters[0].device)
        loss = loss_module.actor_loss(tensordict)["loss_objective"]
        gradient = _flat(torch.autograd.grad(loss, parameters))
        moves = gradient.square().sum() > 0
        if not on_device and not bool(moves):
            zero = gradient.new_zeros(())
            return TensorDict(loss=zero, kl=zero, backtrack_steps=zero)
        kl_gradient = _flat(torch.autograd.grad(loss_module.kl(tensordict), parameters, create_graph=True))

        def fisher_product(vector):
            product = _flat(torch.autograd.grad(kl_gradient @ vector, parameters, retain_graph=True))
            return product + self.damping_coefficient * vector

        direction = self._solve(fisher_product, gradient)
        if on_device:  # g = 0 gives a NaN direction (0 / 0): a zero one keeps the evaluations finite
            direction = torch.where(moves, direction, 0.0)
        step_size = torch.sqrt(2 * self.constraint_threshold / (direction @ fisher_product(direction) + 1e-8))
        start, start_loss = _flat(parameters).detach().clone(), loss.detach()
        with torch.no_grad():
            if on_device:
                return self._search_on_device(loss_module, tensordict, start, start_loss, step_size, direction,
                                              moves)
            for index in range(self.backtrack_steps):
                self._assign(start - step_size * self.backtrack_coefficient ** index * direction)
                kl, loss = loss_module.kl(tensordict), loss_module.actor_loss(tensordict)["loss_objective"]
                if bool((kl <= self.constraint_threshold) & (loss <= start_loss)):  # one read
                    steps = index + 1
                    break
            else:
                self._assign(start)
                kl, loss = loss_module.kl(tensordict), loss_module.actor_loss(tensordict)["loss_objective"]
                steps = self.backtrack_steps + 1
        return TensorDict(loss=loss, kl=kl, backtrack_steps=torch.tensor(float(steps), device=loss.device))

    def _search_on_device(self, loss_module, tensordict, start, start_loss, step_size, direction, moves):
        """The backtracking line search without a host read (see the class)."""
        def evaluate():
            return loss_module.kl(tensordict), loss_module.actor_loss(tensordict)["loss_objective"]

        kl, loss = evaluate()  # at theta_0, what a failed search restores and reports
        kept, steps = start, torch.full_like(loss, self.backtrack_steps + 1)
        found = torch.zeros_like(moves)
        for index in range(self.backtrack_steps):
            candidate = start - step_size * self.backtrack_coefficient ** index * direction
            self._assign(candidate)
            candidate_kl, candidate_loss = evaluate()
            first = ~found & (candidate_kl <= self.constraint_threshold) & (candidate_loss <= start_loss)
            kept, steps = torch.where(first, candidate, kept), torch.where(first, index + 1.0, steps)
            kl, loss = torch.where(first, candidate_kl, kl), torch.where(first, candidate_loss, loss)
            found = found | first
        self._assign(torch.where(moves, kept, start))
        return TensorDict(loss=torch.where(moves, loss, 0.0), kl=torch.where(moves, kl, 0.0),
                          backtrack_steps=torch.where(moves, steps, 0.0))

    def _solve(self, product, b):
        """Conjugate gradient for product(x) = b, starting from x = 0."""
        x, r = torch.zeros_like(b), b.clone()
        p, r_dot = r.clone(), r @ r
        for _ in range(self.conjugate_gradient_steps):
            z = product(p)
            alpha = r_dot / (p @ z + 1e-8)
            x += alpha * p
            r -= alpha * z
            r_dot, r_dot_old = r @ r, r_dot
            p = r + (r_dot / r_dot_old) * p
        return x

    def _assign(self, vector):
        offset = 0
        for parameter in self.parameters:
            size = parameter.numel()
            parameter.copy_(vector[offset:offset + size].view_as(parameter))
            offset += size

    def state_dict(self):
        return {}

    def load_state_dict(self, state):
        pass
