"""ROS bags and MCAP: ingest through a policy, export what was kept, filter bags.

Built on `rosbags` (pure Python): ROS 1 bags, ROS 2 bags in SQLite3 and MCAP storage, and
bare ``.mcap`` / ``.db3`` files::

    from robolethe.io import ingest, export, filter_bag
    ingest(["run.bag"], "run.ltm", policy="table1-6")        # bag → LTM through a policy
    export("run.ltm", "kept.mcap")                            # LTM → bag (Foxglove, ros2 bag)
    filter_bag("run.mcap", "small.mcap", policy="table1-6")   # bag → bag, streaming

Topics become entities by a topic map (:mod:`robolethe.io.topicmap`); message layouts are
in :mod:`robolethe.io.convert`.
"""

from robolethe.io.errors import BagError, MapError
from robolethe.io.export import ExportReport, export
from robolethe.io.filter import FilterReport, filter_bag
from robolethe.io.ingest import IngestReport, ingest
from robolethe.io.reader import BagReader
from robolethe.io.topicmap import FramePair, TopicMap, TopicRule
from robolethe.io.writer import BagWriter

__all__ = ["BagError", "BagReader", "BagWriter", "ExportReport", "FilterReport", "FramePair",
           "IngestReport", "MapError", "TopicMap", "TopicRule", "export", "filter_bag",
           "ingest"]
