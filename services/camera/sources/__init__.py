"""Frame sources of the camera service, one module a source: the simulator's keys (``sim``), a
recorded MCAP file (``replay``), a ROS recording, bag or MCAP (``rosbag``), a real device
(``device``); what the two recordings share (the playback schedule) is in ``playback``.

A source runs as ``await source.run(emit)`` and calls ``emit(frame, stamp_ns, source_stamp_ns)``
for every depth or infrared frame it gets, with ``frame.header.seq`` left as the source numbered
it (the node counts gaps from it). Sources do I/O by nature, so they are kept apart from the
pure filters. Each module imports only its own source's libraries (mcap, rosbags, open3d), and
only when the source runs.
"""
