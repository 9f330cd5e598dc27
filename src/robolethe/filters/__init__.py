"""Forgetting mechanisms: online filters (frequency, similarity) and offline ones."""

from robolethe.filters.base import Decision, OnlineFilter
from robolethe.filters.chain import FilterChain
from robolethe.filters.frequency import FrequencyFilter
from robolethe.filters.similarity import SimilarityFilter

__all__ = ["Decision", "FilterChain", "FrequencyFilter", "OnlineFilter", "SimilarityFilter"]
