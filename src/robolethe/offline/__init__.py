"""The offline pass (``sleep``): what the memory forgets while the robot is idle.

* :mod:`.sleep` runs it: per entity decay, encoding, the latent filter, ``keep_raw`` and
  storage tiers; then, across entities, budgeted eviction.
* The mechanisms and their parameters, each a module: :mod:`.decay` (Eq. 2),
  :mod:`.encoding` (the autoencoder step's parameters), :mod:`.latent` (Eq. 3),
  :mod:`.tiers` (storage tiers' parameters) and :mod:`.demote` (the tier step and the
  budget's demotion), :mod:`.value` (a snapshot's value) and :mod:`.evict` (eviction to a
  budget).

Nothing is imported here, so the policy loader can use the parameter modules without
loading the pass.
"""
