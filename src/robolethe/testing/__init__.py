"""Harnesses and generated data for tests, benchmarks and the online demo; not for robots.

- :mod:`robolethe.testing.synthetic`: the generated camera and joint stream (and its frames
  alone, for encoder training), deterministic per seed.
- :mod:`robolethe.testing.crash`: crash-safety trials (SIGKILL while consolidating or
  sleeping, then check the LTM); ``benchmarks/stress_crash.py`` runs many.

Nothing is imported here: each harness loads what it needs.
"""
