"""Build hook for the one C extension; the project's metadata lives in pyproject.toml.

``robolethe.filters._kernels`` (the camera's online distances in one pass, holding the GIL;
docs/ARCHITECTURE.md §Online filters) is optional: where it cannot be built (no C compiler),
the install goes on and the filters use OpenCV, with the same verdicts.
"""

from setuptools import Extension, setup

setup(ext_modules=[Extension("robolethe.filters._kernels",
                             sources=["src/robolethe/filters/_kernels.c"], optional=True)])
