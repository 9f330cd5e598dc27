"""Build hook for the one C extension; the project's metadata lives in pyproject.toml.

``robolethe.filters._kernels`` (the camera's online distances in one pass, holding the GIL,
Eq. 1's MSE for robot-state vectors, and whole blocks of snapshots through the frequency and
similarity filters; docs/ARCHITECTURE.md §Equations) is optional: where
it cannot be built (no C compiler), the install goes on and the filters use OpenCV and Python
floats, with the same verdicts.
"""

import sys

from setuptools import Extension, setup

# No fused multiply-add contraction: the state filters' sums must be plain double arithmetic,
# the same in both ways of deciding and on every platform (GCC contracts by default on ARM).
FLAGS = [] if sys.platform == "win32" else ["-ffp-contract=off"]

setup(ext_modules=[Extension("robolethe.filters._kernels",
                             sources=["src/robolethe/filters/_kernels.c"],
                             extra_compile_args=FLAGS, optional=True)])
