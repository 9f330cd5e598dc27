"""Forgetting mechanisms: online filters (frequency, similarity with a fixed or a
budget-following threshold) and offline ones (decay, encoding, latent)."""

from robolethe.filters.adaptive import AdaptiveSimilarityFilter
from robolethe.filters.base import Decision, OnlineFilter
from robolethe.filters.chain import FilterChain
from robolethe.filters.decay import DecayFilter
from robolethe.filters.encoding import EncodingStep
from robolethe.filters.frequency import FrequencyFilter
from robolethe.filters.latent import LatentFilter
from robolethe.filters.similarity import SimilarityFilter

__all__ = ["AdaptiveSimilarityFilter", "Decision", "DecayFilter", "EncodingStep", "FilterChain",
           "FrequencyFilter", "LatentFilter", "OnlineFilter", "SimilarityFilter"]
