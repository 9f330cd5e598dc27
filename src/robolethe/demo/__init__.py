"""The two demos behind ``robolethe demo``.

- :mod:`robolethe.demo.household` (``make demo``): the main job in small: a simulated
  household episode recorded through a policy, slept on, then "where did I last see each
  object?" scored against the episode without forgetting. Minutes.
- :mod:`robolethe.demo.online` (``robolethe demo --synthetic``): only the online filters,
  on a generated stream, with the ledger's reasons. Seconds.

Nothing is imported here: each demo loads what it needs when it runs.
"""
