"""robolethe on a live ROS 2 graph, without a ROS install.

- :mod:`.dds` — ROS 2's mapping onto DDS through the Cyclone DDS binding (the ``ros``
  extra): topic and type names, DDS types built at run time from the typestore's message
  definitions, CDR payloads byte-identical to rosbag2's, type hashes (``RIHS01_…``) in the
  endpoints' user data, QoS that matches ROS 2's, a loopback-only configuration, and
  discovery of what the graph publishes.

Importing this package (or :mod:`.dds`) imports no DDS binding; it loads on first use.
"""
