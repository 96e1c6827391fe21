"""The live view: ``tmsbot view`` bridges the bus to Foxglove's WebSocket protocol.

The same ``/viz/*`` channels the recorder writes (services/recorder/foxglove.py), sent live on
one port, ``ws://localhost:8765``, in either Foxglove subprotocol: ``foxglove.sdk.v1`` by the
official foxglove-sdk server (the Foxglove app), ``foxglove.websocket.v1`` by our own server on
the ``websockets`` library (Foxglove Studio 1.x, Lichtblick, ``@foxglove/ws-protocol``). A front
(front.py) reads each upgrade request and hands the connection to the server of the
subprotocol it offers (negotiate.py).
"""
