"""The online filters: what decides, at consolidation, whether a snapshot enters the LTM
(frequency, similarity with a fixed or a budget-following threshold, the chain of them). The
offline mechanisms (decay, encoding, the latent filter, tiers, value) are in
:mod:`robolethe.offline`."""

from robolethe.filters.adaptive import AdaptiveSimilarityFilter
from robolethe.filters.base import Decision, OnlineFilter
from robolethe.filters.chain import FilterChain
from robolethe.filters.frequency import FrequencyFilter
from robolethe.filters.similarity import SimilarityFilter

__all__ = ["AdaptiveSimilarityFilter", "Decision", "FilterChain", "FrequencyFilter",
           "OnlineFilter", "SimilarityFilter"]
