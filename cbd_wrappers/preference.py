"""The belief-preference distribution b (eq. 7): the one place it is written.

    b(a|s) = (1 − β) π(a|s) + β P_k(a),     k = the category of s

π is the agent's own action distribution and P_k the belief of the category (a
:class:`~cbd_wrappers.BeliefStore` prior). Every consumer (the three CleanRL-style scripts and
the three SB3 classes) imports these functions and writes none of them itself.

Discrete actions
    :func:`mixture_probs` and :func:`mixture_log_probs` are the mixture in probability and in log
    space. :func:`discrete_preference` is CBDQ's b (eqs. 12-13): π is a smoothing ``q`` of
    Q-values from Table 2 (:mod:`cbd_wrappers.smoothing`). :func:`sample_categorical` draws from
    a batch of distributions by inverse CDF, with the caller's uniforms, so a script's random
    stream stays its own. :func:`categorical_entropy` is the entropy of a categorical.

Continuous actions (CBDSAC, eqs. 15-19)
    :func:`gaussian_preference` is the moment blend in pre-squash (pre-tanh) space,
    μ_b = (1 − β)μ_π + βμ_k and σ²_b = (1 − β)σ²_π + βσ²_k, returned as (μ_b, log σ_b).
    :func:`squashed_log_prob` is log b(a|s) of a = tanh(u)·scale + bias with its tanh
    correction, and :func:`sample_squashed` draws a reparameterised sample.

β is a number or a (B,) tensor (one β per row). Everything is torch and batched: (B, A) for
discrete, (B, D) for continuous.

Exactness at the ends. β = 0 returns π bit for bit and β = 1 returns P_k bit for bit, in both
spaces: the CBD-off equivalence tests (``--beta-final 0`` equals the plain baseline) rest on it.
The Gaussian blend is written as μ_π + β(μ_k − μ_π) and log σ_π + ½ log((1 − β) + β σ²_k/σ²_π)
so that β = 0 adds exact zeros.

The one numerical floor. The blended log-std is floored at :data:`LOG_STD_FLOOR` = −20 (SB3's
``LOG_STD_MIN``). It is below any actor's own minimum (CleanRL's SAC clamps at −5, SB3's at −20),
so it never binds at β = 0, and it keeps a degenerate belief (σ²_k → 0 at β = 1) from producing
−inf log-std and NaN gradients. The tanh correction needs no floor of its own: it is computed as
log(1 − tanh²u) = 2(log 2 − u − softplus(−2u)), which is exact and finite for every u, where the
usual log(1 − tanh²u + 1e-6) is biased for |u| ≳ 7. Discrete probabilities need no floor:
store priors are Dirichlet-smoothed, so P_k > 0, and log 0 = −inf is handled exactly by
``logaddexp``.

The entropy of CBDPPO. Both frameworks regularise with the entropy of π_θ, not of b. P_k is a
constant of the loss, so the bonus can only act through π_θ, and the entropy of b would pass
its gradient to π_θ scaled by up to (1 − β): as β grows it would switch PPO's regulariser off
exactly when the policy is most constrained by the prior. With π's entropy the bonus is PPO's at
every β, and β = 0 is PPO either way.

Example:
    >>> import torch
    >>> pi = torch.tensor([[0.8, 0.2]])
    >>> prior = torch.tensor([[0.5, 0.5]])
    >>> mixture_probs(pi, prior, 0.5).tolist()
    [[0.6499999761581421, 0.3499999940395355]]
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from cbd_wrappers.smoothing import smooth

LOG_STD_FLOOR = -20.0
"""Floor of the blended log-std, log σ_b ≥ −20 (see the module docstring)."""

_LOG_2 = math.log(2.0)
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)

Beta = float | torch.Tensor


def _beta_column(beta: Beta, like: torch.Tensor) -> float | torch.Tensor:
    """β as a Python number, or as a tensor that broadcasts against (B, A): a (B,) β as (B, 1).

    A number stays a number: checking it costs no tensor ops, and the formulas below take it as
    a scalar, which matters on paths that call them once per small batch.
    """
    if not isinstance(beta, torch.Tensor):
        value = float(beta)
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"beta must lie in [0, 1], got {beta}")
        return value
    b = beta.to(dtype=like.dtype, device=like.device)
    if b.ndim == 1:
        if like.ndim < 2 or b.shape[0] != like.shape[0]:
            raise ValueError(
                f"a per-row beta needs one value per row: got {tuple(b.shape)} for a batch of "
                f"shape {tuple(like.shape)}"
            )
        b = b[:, None]
    elif b.ndim > 1:
        raise ValueError(f"beta must be a number or a (B,) tensor, got shape {tuple(b.shape)}")
    # A tensor β on an accelerator is not checked: reading it back would sync every call.
    if b.device.type == "cpu" and not bool(((b >= 0) & (b <= 1)).all()):
        raise ValueError(f"beta must lie in [0, 1], got {beta}")
    return b


def _log_or_minus_inf(x: float) -> float:
    return math.log(x) if x > 0 else -math.inf


def mixture_probs(pi: torch.Tensor, prior: torch.Tensor, beta: Beta) -> torch.Tensor:
    """Eq. 7 in probability space: b = (1 − β)π + βP_k, (B, A).

    Written as ``torch.lerp``, one kernel that is exact at both ends (π at β = 0, P_k at β = 1).

    Example:
        >>> import torch
        >>> mixture_probs(torch.tensor([[1.0, 0.0]]), torch.tensor([[0.25, 0.75]]), 1.0).tolist()
        [[0.25, 0.75]]
    """
    return torch.lerp(pi, prior.to(pi.dtype), _beta_column(beta, pi))


def mixture_log_probs(log_pi: torch.Tensor, log_prior: torch.Tensor, beta: Beta) -> torch.Tensor:
    """Eq. 7 in log space: log b = logaddexp(log(1 − β) + log π, log β + log P_k), (B, A).

    Stable for tiny π. At β = 0 the second term is −inf and the result is ``log_pi`` exactly (its
    gradient too); at β = 1 it is ``log_prior`` exactly.

    Example:
        >>> import torch
        >>> out = mixture_log_probs(torch.tensor([[0.0, -math.inf]]),
        ...                         torch.log(torch.tensor([[0.5, 0.5]])), 0.5)
        >>> out.exp().tolist()
        [[0.75, 0.25]]
    """
    b = _beta_column(beta, log_pi)
    log_prior = log_prior.to(log_pi.dtype)
    if isinstance(b, float):
        log_keep, log_b = _log_or_minus_inf(1.0 - b), _log_or_minus_inf(b)
        return torch.logaddexp(log_pi + log_keep, log_prior + log_b)
    return torch.logaddexp(log_pi + torch.log1p(-b), log_prior + torch.log(b))


def discrete_preference(
    q_values: torch.Tensor,
    prior: torch.Tensor | None,
    beta: Beta,
    smoothing: str = "max",
    temperature: float = 1.0,
    top_k: int = 2,
) -> torch.Tensor:
    """CBDQ's b (eqs. 12-13): (1 − β)·q(·|s') + β·P_k, with q a Table 2 smoothing of Q-values.

    ``prior=None`` (no store: the baseline) returns q itself. ``smoothing="bayesian"`` reads
    Table 2's row as prior times likelihood, q ∝ P_k(a)·exp(Q(a)/τ) (``Q_adjusted = Q + τ log
    P_k``), so with a store P_k enters q whatever β is: β = 0 is then the Bayesian-smoothed
    target, not DQN's. Without a store its prior is uniform and q is a plain softmax.

    Example:
        >>> import torch
        >>> q = torch.tensor([[1.0, 2.0]])
        >>> discrete_preference(q, torch.tensor([[0.5, 0.5]]), 0.5).tolist()
        [[0.25, 0.75]]
    """
    prior_mean: torch.Tensor | float = 0.0
    if prior is not None:
        prior = prior.to(q_values.dtype)
        if smoothing == "bayesian":
            prior_mean = temperature * torch.log(prior)
    q = smooth(smoothing, q_values, temperature, top_k, prior_mean)
    if prior is None:
        return q
    return mixture_probs(q, prior, beta)


def sample_categorical(probs: torch.Tensor, uniform: torch.Tensor) -> torch.Tensor:
    """One draw per row of ``probs`` (B, A) by inverse CDF, from ``uniform`` (B,) in [0, 1).

    The caller supplies the uniforms, so that its random stream (numpy or torch) is its own and
    is consumed identically whatever the distribution. Rows need not be normalised.

    Example:
        >>> import torch
        >>> probs = torch.tensor([[0.5, 0.5], [0.1, 0.9]])
        >>> sample_categorical(probs, torch.tensor([0.6, 0.05])).tolist()
        [1, 0]
    """
    cdf = torch.cumsum(probs.to(torch.float64), dim=1)
    u = uniform.to(torch.float64).reshape(-1, 1) * cdf[:, -1:]
    idx = (u >= cdf).sum(dim=1)
    return idx.clamp_max(probs.shape[1] - 1)


def categorical_entropy(log_probs: torch.Tensor) -> torch.Tensor:
    """H = −Σ_a p(a) log p(a) of each row of log-probabilities, (B, A) -> (B,); 0·log 0 = 0.

    Example:
        >>> import torch
        >>> round(float(categorical_entropy(torch.log(torch.tensor([[0.5, 0.5]])))[0]), 4)
        0.6931
    """
    p_log_p = torch.where(log_probs > -math.inf, log_probs.exp() * log_probs, 0.0)
    return -p_log_p.sum(dim=-1)


def gaussian_preference(
    mean_pi: torch.Tensor,
    log_std_pi: torch.Tensor,
    prior_mean: torch.Tensor,
    prior_var: torch.Tensor,
    beta: Beta,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Eqs. 15-16 in pre-squash space: (μ_b, log σ_b) of the moment blend of π and N(μ_k, σ²_k).

    The prior is a constant of the loss (detached): gradients reach μ_π and σ_π only. β = 0
    returns ``mean_pi`` and ``log_std_pi`` bit for bit, and β = 1 the belief's mean and log σ_k
    (per row too).

    Example:
        >>> import torch
        >>> mean, log_std = gaussian_preference(torch.tensor([[0.0]]), torch.tensor([[0.0]]),
        ...                                     torch.tensor([[2.0]]), torch.tensor([[3.0]]), 0.5)
        >>> mean.item(), round(log_std.exp().square().item(), 6)
        (1.0, 2.0)
    """
    b = _beta_column(beta, mean_pi)
    if isinstance(b, float) and b == 0.0:
        return mean_pi, log_std_pi.clamp_min(LOG_STD_FLOOR)
    if prior_mean.requires_grad or prior_var.requires_grad:
        prior_mean, prior_var = prior_mean.detach(), prior_var.detach()
    dtype = mean_pi.dtype
    if prior_mean.dtype != dtype or prior_var.dtype != dtype:
        prior_mean, prior_var = prior_mean.to(dtype), prior_var.to(dtype)
    # torch.lerp is exact at both ends, so β = 1 rows are the belief itself. SAC and CBDSAC call
    # this several times per update: seven tensor ops (and their backward) instead of fifteen.
    mean = torch.lerp(mean_pi, prior_mean, b)
    var = torch.lerp(torch.exp(2 * log_std_pi), prior_var, b)
    # Floored so that a zero belief variance at β = 1 cannot give log 0.
    log_std = 0.5 * torch.log(var.clamp_min(1e-30))
    if not isinstance(b, float):  # per-row β: its zero rows are the policy's log σ bit for bit
        log_std = torch.where(b == 0, log_std_pi, log_std)
    return mean, log_std.clamp_min(LOG_STD_FLOOR)


def log_tanh_jacobian(u: torch.Tensor) -> torch.Tensor:
    """log(1 − tanh²u), elementwise, exactly: 2(log 2 − u − softplus(−2u)).

    Example:
        >>> import torch
        >>> log_tanh_jacobian(torch.tensor([0.0, 50.0])).tolist()
        [0.0, -98.61370849609375]
    """
    return 2.0 * (_LOG_2 - u - F.softplus(-2.0 * u))


def squashed_log_prob(
    u: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor, scale: torch.Tensor | float = 1.0
) -> torch.Tensor:
    """log b(a|s) of a = tanh(u)·scale + bias for u ~ N(mean, σ²): (B, 1), tanh-corrected.

    Example:
        >>> import torch
        >>> zero = torch.zeros(1, 1)
        >>> round(squashed_log_prob(zero, zero, zero).item(), 6)  # log N(0; 0, 1)
        -0.918939
    """
    z = (u - mean) * torch.exp(-log_std)
    log_normal = -0.5 * z.square() - log_std - _LOG_SQRT_2PI
    scale_t = torch.as_tensor(scale, dtype=u.dtype, device=u.device)
    log_det = log_tanh_jacobian(u) + torch.log(scale_t)
    return (log_normal - log_det).sum(dim=-1, keepdim=True)


def sample_squashed(
    mean: torch.Tensor,
    log_std: torch.Tensor,
    scale: torch.Tensor | float = 1.0,
    bias: torch.Tensor | float = 0.0,
    noise: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A reparameterised draw from the squashed Gaussian: (action, log b(action|s), mean action).

    ``noise`` is standard normal of ``mean``'s shape (drawn with ``torch.randn_like`` if None).
    The mean action tanh(μ)·scale + bias is the deterministic (evaluation) action.

    Example:
        >>> import torch
        >>> zero = torch.zeros(1, 2)
        >>> action, log_prob, mean_action = sample_squashed(zero, zero, noise=zero)
        >>> action.tolist(), log_prob.shape
        ([[0.0, 0.0]], torch.Size([1, 1]))
    """
    eps = torch.randn_like(mean) if noise is None else noise
    u = mean + torch.exp(log_std) * eps
    action = torch.tanh(u) * scale + bias
    log_prob = squashed_log_prob(u, mean, log_std, scale)
    mean_action = torch.tanh(mean) * scale + bias
    return action, log_prob, mean_action
