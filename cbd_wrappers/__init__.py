"""cbd_wrappers: Cognitive Belief-Driven RL as framework-agnostic Gymnasium wrappers.

The public API:

* :class:`BeliefStore`: categorise observations, learn per-category beliefs over actions, look
  up priors (numpy or torch), save/load without pickle; :class:`UniformPriorStore` and
  :class:`ShuffledCategoriesStore`, the fair trial's ablations (``ablation=...``).
* :class:`CBDBeliefWrapper` and :class:`CBDBeliefVectorWrapper`: feed a store from an env and put
  ``info["cbd"]`` in every info dict.
* :func:`evaluation_mode`: evaluate a policy through those wrappers (frozen store, no
  blending, then everything as it was).
* schedules (β, ε, temperature) and the smoothed Bellman strategies of Table 2.
"""

from cbd_wrappers.ablations import ShuffledCategoriesStore, UniformPriorStore
from cbd_wrappers.beliefs import FrequencyBelief, GaussianBelief, gaussian_posterior
from cbd_wrappers.categories import ConceptualCategories, OnlineKMeans, reported_categories
from cbd_wrappers.evaluation import evaluation_mode, find_cbd_wrappers
from cbd_wrappers.features import (
    FlattenFeaturizer,
    OneHotFeaturizer,
    PixelFeaturizer,
    RunningNormalizer,
    make_featurizer,
)
from cbd_wrappers.schedules import (
    ConstantSchedule,
    CosineSchedule,
    ExponentialSchedule,
    LinearSchedule,
    Schedule,
    make_schedule,
)
from cbd_wrappers.smoothing import (
    SMOOTHINGS,
    bayesian,
    clipped_max,
    clipped_softmax,
    expected_value,
    greedy,
    smooth,
    softmax,
)
from cbd_wrappers.store import BeliefStore
from cbd_wrappers.wrappers import CBDBeliefVectorWrapper, CBDBeliefWrapper

__version__ = "0.1.0"

__all__ = [
    "SMOOTHINGS",
    "BeliefStore",
    "CBDBeliefVectorWrapper",
    "CBDBeliefWrapper",
    "ConceptualCategories",
    "ConstantSchedule",
    "CosineSchedule",
    "ExponentialSchedule",
    "FlattenFeaturizer",
    "FrequencyBelief",
    "GaussianBelief",
    "LinearSchedule",
    "OneHotFeaturizer",
    "OnlineKMeans",
    "PixelFeaturizer",
    "RunningNormalizer",
    "Schedule",
    "ShuffledCategoriesStore",
    "UniformPriorStore",
    "bayesian",
    "clipped_max",
    "clipped_softmax",
    "evaluation_mode",
    "expected_value",
    "find_cbd_wrappers",
    "gaussian_posterior",
    "greedy",
    "make_featurizer",
    "make_schedule",
    "reported_categories",
    "smooth",
    "softmax",
]
