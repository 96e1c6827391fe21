"""recorder service: every key on the bus into an MCAP file, playback, and the run report.

``node.py`` records (``tmsbot run recorder`` / ``tmsbot record``), ``reader.py`` reads files
even when cut by a kill, ``play.py`` republishes them (``tmsbot play``), ``report.py`` turns
messages into figures (``tmsbot report``, fields in ``REPORT_FIELDS.md``), ``plots.py`` draws them.
"""
