"""stimulator service: runs a TMS protocol on a stimulator (simulated, Magstim, MagVenture or an
external trigger), fires a pulse only while the coil is on target, and records every pulse.

Pure rooms: ``protocols`` (the schedule and its device limits), ``schedule`` (pause, resume,
abort, hold-back), ``gate`` (is a pulse allowed now), ``record`` (where a pulse landed),
``export`` (navigators' file formats); backends one file each; ``node`` wires them to the bus.
"""
