"""Fleet scale: many robots' memories in one Lance store on object storage, queried across
robots, and forgetting run over many memories as Ray tasks (the ``fleet`` extra).

- :mod:`.store` — the store's datasets, upserts, compaction (:class:`FleetStore`);
- :mod:`.publish` — ``robolethe publish``: an LTM's difference into the store;
- :mod:`.query` — :class:`FleetTimeline`, :func:`last_seen`, :func:`similar`;
- :mod:`.compute` — Ray tasks (:func:`sleep_many`, :func:`run_tasks`);
- :mod:`.cli` — ``publish`` and the ``fleet`` command group.

Importing this package imports neither Lance nor Ray; they load on first use.
"""

from __future__ import annotations

from robolethe.fleet.errors import FleetError

__all__ = ["FleetError"]
