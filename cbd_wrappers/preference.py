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

Fusion beyond the paper (its §7: "adaptive fusion, e.g. precision-weighted updates")
    ``fusion="fixed"`` (the default, eq. 7) blends with β_t itself. ``fusion="evidence"`` gives
    each row the β of its category's evidence, β_k = β_t · n_k / (n_k + n₀)
    (:func:`evidence_beta`, :func:`fuse_beta`; n_k is the belief's ``evidence()`` at the row's
    category), so a category seen a few times barely moves b and a well-known one moves it by
    β_t. β_k is a per-row β: every function here takes it as it is, so it enters eq. 7 for
    discrete actions, b = (1 − β_k)π + β_k P_k, and the Gaussian moment blend alike. For
    Gaussians ``gaussian_preference(..., blend="precision")`` is the precision-weighted
    product instead of the moment blend (with β_t or β_k alike): the normalised
    N(μ_π, σ²_π)^(1−β) · N(μ_k, σ²_k)^β, the Gaussian with
    1/σ²_b = (1 − β)/σ²_π + β/σ²_k and μ_b = σ²_b((1 − β)μ_π/σ²_π + βμ_k/σ²_k), so the
    belief pulls the mean by its precision relative to the policy's, not by β alone.
    ``evidence_beta`` takes numpy arrays too (the wrappers' blended draws are numpy).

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

import numpy as np
import torch
import torch.nn.functional as F

from cbd_wrappers.smoothing import smooth

LOG_STD_FLOOR = -20.0
"""Floor of the blended log-std, log σ_b ≥ −20 (see the module docstring)."""

_LOG_2 = math.log(2.0)
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)

Beta = float | torch.Tensor

FUSIONS = ("fixed", "evidence")
"""How β is chosen per row: β_t itself (eq. 7), or β_k = β_t·n_k/(n_k + n₀)."""

GAUSSIAN_BLENDS = ("moment", "precision")
"""How two Gaussians are fused: the moment blend (eqs. 15-16), or the precision-weighted
product (§7)."""

EVIDENCE_N0 = 10.0
"""The default n₀ of evidence fusion: the evidence at which a category gets half of β_t.

Ten pairs give ½β_t, a hundred 0.91β_t, a thousand 0.99β_t: a category reaches nearly full
weight within its first few hundred visits, a small part of any run here (the store's warm-up
alone is 1,000 observations), so the fusion changes what rare and new categories do to b and
leaves the mature ones at β_t."""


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


def _check_beta_values(beta: Beta | np.ndarray) -> None:
    """β in [0, 1] (a number, a numpy array or a CPU tensor; an accelerator's is not read)."""
    if isinstance(beta, torch.Tensor):
        if beta.device.type == "cpu" and not bool(((beta >= 0) & (beta <= 1)).all()):
            raise ValueError(f"beta must lie in [0, 1], got {beta}")
        return
    values = np.asarray(beta, dtype=np.float64)
    if not ((values >= 0) & (values <= 1)).all():
        raise ValueError(f"beta must lie in [0, 1], got {beta}")


def evidence_beta(
    beta: Beta | np.ndarray, evidence: torch.Tensor | np.ndarray, n0: float = EVIDENCE_N0
) -> torch.Tensor | np.ndarray:
    """Evidence fusion's per-row β: β_k = β · n_k / (n_k + n₀), (B,).

    ``beta`` is β_t (a number) or one β per row (B,); ``evidence`` is n_k (B,), the (weighted)
    number of pairs behind each row's belief (finite or +inf, ≥ 0), e.g. the belief's
    ``evidence()`` gathered at the rows' categories. A torch input gives a tensor (on
    ``evidence``'s device, in its float dtype, float32 for integers), numpy a float64 array.

    It is written β·(n_k/(n_k + n₀)), so the ends are exact: n_k = 0 gives β_k = 0 (b is π), and
    wherever n_k/(n_k + n₀) rounds to 1 (n_k = +inf, or n₀ tiny beside n_k) β_k is β itself,
    bit for bit. 0 ≤ β_k ≤ β always (the factor is in [0, 1] after rounding too).

    Example:
        >>> import numpy as np
        >>> evidence_beta(0.5, np.array([0.0, 10.0, 90.0, np.inf]), n0=10.0).tolist()
        [0.0, 0.25, 0.45, 0.5]
    """
    n0 = float(n0)
    if not 0.0 < n0 < math.inf:
        raise ValueError(f"n0 must be a finite number > 0, got {n0}")
    if isinstance(evidence, torch.Tensor) or isinstance(beta, torch.Tensor):
        like = evidence if isinstance(evidence, torch.Tensor) else beta
        assert isinstance(like, torch.Tensor)
        dtype = like.dtype if like.is_floating_point() else torch.float32
        n = torch.as_tensor(evidence, dtype=dtype, device=like.device)
        if n.ndim != 1:
            raise ValueError(f"evidence must be (B,), got shape {tuple(n.shape)}")
        if n.device.type == "cpu" and not bool(((n >= 0) & ~torch.isnan(n)).all()):
            raise ValueError("evidence must be >= 0 (no NaN)")
        _check_beta_values(beta)
        # n = 0 is written as 0 (not 0/n₀, which is 0/0 where n₀ underflows in float32).
        factor = torch.where(torch.isinf(n), 1.0, torch.where(n > 0, n / (n + n0), 0.0))
        b = beta.to(dtype=dtype, device=n.device) if isinstance(beta, torch.Tensor) else beta
        return b * factor
    n = np.asarray(evidence, dtype=np.float64)
    if n.ndim != 1:
        raise ValueError(f"evidence must be (B,), got shape {n.shape}")
    if not ((n >= 0) & ~np.isnan(n)).all():
        raise ValueError("evidence must be >= 0 (no NaN)")
    _check_beta_values(beta)
    with np.errstate(invalid="ignore"):  # inf / inf, replaced by 1 below
        factor = np.where(np.isinf(n), 1.0, np.where(n > 0, n / (n + n0), 0.0))
    return np.asarray(beta, dtype=np.float64) * factor


def fuse_beta(
    beta: Beta | np.ndarray,
    evidence: torch.Tensor | np.ndarray | None = None,
    fusion: str = "fixed",
    n0: float = EVIDENCE_N0,
) -> Beta | np.ndarray:
    """The β eq. 7 blends with under ``fusion``: ``"fixed"`` returns ``beta`` itself (the very
    object: today's blend bit for bit, no evidence needed); ``"evidence"`` returns
    :func:`evidence_beta` of it.

    Example:
        >>> import numpy as np
        >>> fuse_beta(0.3), fuse_beta(0.3, np.array([10.0]), "evidence").tolist()
        (0.3, [0.15])
    """
    if fusion == "fixed":
        return beta
    if fusion != "evidence":
        raise ValueError(f"fusion must be one of {FUSIONS}, got {fusion!r}")
    if evidence is None:
        raise ValueError('fusion="evidence" needs the evidence n_k of each row')
    return evidence_beta(beta, evidence, n0)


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
    blend: str = "moment",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Eqs. 15-16 in pre-squash space: (μ_b, log σ_b) of the moment blend of π and N(μ_k, σ²_k).

    The prior is a constant of the loss (detached): gradients reach μ_π and σ_π only. β = 0
    returns ``mean_pi`` and ``log_std_pi`` bit for bit, and β = 1 the belief's mean and log σ_k
    (per row too). ``blend="precision"`` is the precision-weighted product instead
    (:func:`gaussian_precision_product`, the same ends).

    Example:
        >>> import torch
        >>> mean, log_std = gaussian_preference(torch.tensor([[0.0]]), torch.tensor([[0.0]]),
        ...                                     torch.tensor([[2.0]]), torch.tensor([[3.0]]), 0.5)
        >>> mean.item(), round(log_std.exp().square().item(), 6)
        (1.0, 2.0)
    """
    if blend != "moment":
        if blend == "precision":
            return gaussian_precision_product(mean_pi, log_std_pi, prior_mean, prior_var, beta)
        raise ValueError(f"blend must be one of {GAUSSIAN_BLENDS}, got {blend!r}")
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


def gaussian_precision_product(
    mean_pi: torch.Tensor,
    log_std_pi: torch.Tensor,
    prior_mean: torch.Tensor,
    prior_var: torch.Tensor,
    beta: Beta,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The precision-weighted fusion (§7) in pre-squash space: (μ_b, log σ_b), per dimension.

    The normalised product N(μ_π, σ²_π)^(1−β) · N(μ_k, σ²_k)^β, itself the Gaussian

        1/σ²_b = (1 − β)/σ²_π + β/σ²_k,     μ_b = σ²_b((1 − β)μ_π/σ²_π + βμ_k/σ²_k)
               = μ_π + w(μ_k − μ_π),   w = (β/σ²_k)·σ²_b,

    so the belief pulls the mean by its share of the precision, not by β alone. σ²_b is the
    precision-weighted harmonic mean of σ²_π and σ²_k: between the two, and never wider than
    the moment blend's (1 − β)σ²_π + βσ²_k. It is computed in log-precision space,
    log(1/σ²_b) = logaddexp(log(1 − β) − 2 log σ_π, log β − log σ²_k), and
    w = exp(log β − log σ²_k − log(1/σ²_b)), which overflows for no variances and is exact at
    the ends: β = 0 gives ``mean_pi`` and ``log_std_pi`` bit for bit, β = 1 the belief's mean
    and ½ log σ²_k (what :func:`gaussian_preference` gives there), per row too. The prior is
    detached; σ²_k is floored at 1e-30 and log σ_b at :data:`LOG_STD_FLOOR`, as in the blend.

    Example:
        >>> import torch
        >>> mean, log_std = gaussian_precision_product(
        ...     torch.tensor([[0.0]]), torch.tensor([[0.0]]),  # π = N(0, 1)
        ...     torch.tensor([[2.0]]), torch.tensor([[3.0]]), 0.5)  # P_k = N(2, 3)
        >>> round(mean.item(), 6), round(log_std.exp().square().item(), 6)  # 1/σ² = 2/3, μ = 0.5
        (0.5, 1.5)
    """
    b = _beta_column(beta, mean_pi)
    if isinstance(b, float) and b == 0.0:
        return mean_pi, log_std_pi.clamp_min(LOG_STD_FLOOR)
    if prior_mean.requires_grad or prior_var.requires_grad:
        prior_mean, prior_var = prior_mean.detach(), prior_var.detach()
    dtype = mean_pi.dtype
    if prior_mean.dtype != dtype or prior_var.dtype != dtype:
        prior_mean, prior_var = prior_mean.to(dtype), prior_var.to(dtype)
    if isinstance(b, float):
        log_keep, log_b = _log_or_minus_inf(1.0 - b), _log_or_minus_inf(b)
    else:
        log_keep, log_b = torch.log1p(-b), torch.log(b)
    policy = -2.0 * log_std_pi + log_keep  # log((1 − β)/σ²_π)
    belief = log_b - torch.log(prior_var.clamp_min(1e-30))  # log(β/σ²_k)
    log_precision = torch.logaddexp(policy, belief)
    mean = torch.lerp(mean_pi, prior_mean, torch.exp(belief - log_precision))
    return mean, (-0.5 * log_precision).clamp_min(LOG_STD_FLOOR)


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
