"""Judging a policy on recordings: what it would have kept, and how well that stands in.

* :mod:`.recording` opens any recording (an LTM, a simulator episode folder, a ROS bag) as
  an LTM to read.
* :mod:`.replay` puts a recording through a policy into a new LTM, as the robot would have
  kept it; :mod:`.sweep` does so for many parameter values; :mod:`.fidelity` measures how
  well the kept memory stands in for the recording; :mod:`.tune` finds a static policy that
  meets a byte budget on past recordings.
* :mod:`.cli`: ``robolethe replay``, ``sweep`` and ``fidelity``.

Bags themselves are read and written in :mod:`robolethe.io`.
"""
