"""ROS bags and MCAP: ingest through a policy, export what was kept, filter bags.

Built on `rosbags` (pure Python): ROS 1 bags, ROS 2 bags in SQLite3 and MCAP storage, and
bare ``.mcap`` / ``.db3`` files::

    from robolethe.io import ingest, export, filter_bag
    ingest(["run.bag"], "run.ltm", policy="table1-6")        # bag → LTM through a policy
    export("run.ltm", "kept.mcap")                            # LTM → bag (Foxglove, ros2 bag)
    filter_bag("run.mcap", "small.mcap", policy="table1-6")   # bag → bag, streaming

Topics become entities by a topic map (:mod:`robolethe.io.topicmap`); message layouts are
in :mod:`robolethe.io.convert` and :mod:`robolethe.io.sensors` (every type's fields:
docs/guide/streams.md); the TF tree an LTM kept answers in :mod:`robolethe.io.tf`.

rosbags and the converters are imported on first use of a name below, so that importing a
part of this package (``robolethe.io.cli`` while ``robolethe --help`` is built) stays cheap.
"""

from __future__ import annotations

# Private names: this package has a submodule called `types`.
import importlib as _importlib
import sys as _sys
import types as _types
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from robolethe.io.errors import BagError, MapError
    from robolethe.io.export import ExportReport, export
    from robolethe.io.filter import FilterReport, filter_bag
    from robolethe.io.ingest import IngestReport, ingest
    from robolethe.io.reader import BagReader
    from robolethe.io.topicmap import FramePair, TopicMap, TopicRule
    from robolethe.io.writer import BagWriter

#: Each public name and the module that defines it.
_HOMES = {
    "BagError": "robolethe.io.errors",
    "MapError": "robolethe.io.errors",
    "ExportReport": "robolethe.io.export",
    "export": "robolethe.io.export",
    "FilterReport": "robolethe.io.filter",
    "filter_bag": "robolethe.io.filter",
    "IngestReport": "robolethe.io.ingest",
    "ingest": "robolethe.io.ingest",
    "BagReader": "robolethe.io.reader",
    "FramePair": "robolethe.io.topicmap",
    "TopicMap": "robolethe.io.topicmap",
    "TopicRule": "robolethe.io.topicmap",
    "BagWriter": "robolethe.io.writer",
}

__all__ = ["BagError", "BagReader", "BagWriter", "ExportReport", "FilterReport", "FramePair",
           "IngestReport", "MapError", "TopicMap", "TopicRule", "export", "filter_bag",
           "ingest"]


class _Package(_types.ModuleType):
    # Looked up on every access, not only when missing (a module-level __getattr__): the
    # functions `export` and `ingest` share their names with their submodules, and importing
    # a submodule sets the package attribute of that name to the module.
    def __getattribute__(self, name: str) -> Any:
        home = _HOMES.get(name)
        if home is not None:
            return getattr(_importlib.import_module(home), name)
        return super().__getattribute__(name)


_sys.modules[__name__].__class__ = _Package
