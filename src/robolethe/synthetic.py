"""Deprecated: the generated stream lives in :mod:`robolethe.testing.synthetic`.

Only ``tests/test_sleep.py`` and ``tests/test_check.py`` still import this path; delete this
module once they import ``robolethe.testing.synthetic``.
"""

from __future__ import annotations

import warnings

from robolethe.testing.synthetic import IMAGE_ID, JOINTS_ID, StreamConfig, generate

__all__ = ["IMAGE_ID", "JOINTS_ID", "StreamConfig", "generate"]

warnings.warn("robolethe.synthetic is deprecated: import robolethe.testing.synthetic",
              DeprecationWarning, stacklevel=2)
