from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

# CI runs on 2 shared cores: fewer examples, no deadline (timing is not what we test).
settings.register_profile("ci", max_examples=60, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
