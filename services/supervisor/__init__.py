"""supervisor: ``tmsbot up`` starts the stack's processes, restarts crashed ones, shows status.

``stack.py`` reads and validates the launch spec (``deploy/stack.toml``), ``supervise.py`` runs
each process in its own process group with restart back-off, ``status.py`` follows the services'
heartbeats on the bus, ``cli.py`` adds the ``up`` command to the ``tmsbot`` app.
"""
