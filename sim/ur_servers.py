"""The RTDE, script and dashboard servers of an emulated Universal Robots controller: the sockets
a ``ur_rtde`` client connects to, each client's RTDE session, the dashboard's replies.

- **RTDE** (port 30004), in the wire format of ``sim.ur_rtde_protocol``. Output recipes are sent
  at the frequency each client asked for (at most the controller rate: 125 Hz CB3, 500 Hz
  e-Series).
- **Script** (port 30003): each complete program received goes to
  :meth:`tmsbot.sim.ur_controller.URController.load_program`.
- **Dashboard** (port 29999): the line commands ``ur_rtde`` sends (``PolyscopeVersion``, ``get
  serial number``, ``is in remote control``, ``stop``, ``unlock protective stop``, ``robotmode``,
  ``safetymode``, ``running``, ``programState``, power and popup commands, ``quit``).

The ports are fixed by ``ur_rtde``; several emulators on one machine listen on different
loopback addresses (``127.0.0.2``, ``127.0.0.3``...), which Linux routes to ``lo``.
"""

from __future__ import annotations

import contextlib
import logging
import re
import socket
import struct
import threading
import time

from tmsbot.sim.ur_controller import URController
from tmsbot.sim.ur_rtde_protocol import (
    DATA_PACKAGE,
    FORMATS,
    GET_URCONTROL_VERSION,
    PAUSE,
    REQUEST_PROTOCOL_VERSION,
    SETUP_INPUTS,
    SETUP_OUTPUTS,
    START,
    Recipe,
    input_type,
    output_type,
    package,
    recv_exact,
)

# The emulator's one logger, as before its modules were split (its log lines are unchanged).
log = logging.getLogger("tmsbot.sim.ur_controller")

RTDE_PORT, SCRIPT_PORT, DASHBOARD_PORT = 30004, 30003, 29999


class _RtdeSession:
    """One RTDE client connection: its recipes, its output stream."""

    def __init__(self, servers: URServers, conn: socket.socket) -> None:
        self.servers, self.conn = servers, conn
        self.controller = servers.controller
        self.outputs: dict[int, tuple[Recipe, float]] = {}
        self.inputs: dict[int, Recipe] = {}
        self.protocol = 1
        self.started = threading.Event()
        self.send_lock = threading.Lock()
        self.closed = False

    def send(self, kind: int, payload: bytes) -> None:
        with self.send_lock:
            self.conn.sendall(package(kind, payload))

    def serve(self) -> None:
        sender = threading.Thread(target=self._stream, daemon=True, name="rtde-out")
        sender.start()
        try:
            while not self.closed:
                size, kind = struct.unpack(">HB", recv_exact(self.conn, 3))
                self._handle(kind, recv_exact(self.conn, size - 3))
        except (ConnectionError, OSError):
            pass
        finally:
            self.close()
            sender.join(timeout=1.0)

    def close(self) -> None:
        self.closed = True
        self.started.clear()
        self.servers.release_inputs(self)
        with contextlib.suppress(OSError):
            self.conn.shutdown(socket.SHUT_RDWR)
        self.conn.close()

    def _handle(self, kind: int, payload: bytes) -> None:
        if kind == REQUEST_PROTOCOL_VERSION:
            (version,) = struct.unpack(">H", payload[:2])
            ok = version in (1, 2)
            if ok:
                self.protocol = version
            self.send(kind, struct.pack(">B", ok))
        elif kind == GET_URCONTROL_VERSION:
            self.send(kind, struct.pack(">IIII", *self.controller.version))
        elif kind == SETUP_OUTPUTS:
            self._setup_outputs(payload)
        elif kind == SETUP_INPUTS:
            self._setup_inputs(payload)
        elif kind == START:
            self.send(kind, struct.pack(">B", 1))
            self.started.set()
        elif kind == PAUSE:
            self.started.clear()
            self.send(kind, struct.pack(">B", 1))
        elif kind == DATA_PACKAGE:
            recipe = self.inputs.get(payload[0])
            if recipe is None:
                return
            values = struct.unpack(recipe.fmt, payload[1 : 1 + struct.calcsize(recipe.fmt)])
            with self.controller.lock:
                i = 0
                for name, kind_ in zip(recipe.names, recipe.types, strict=True):
                    n = 6 if kind_.startswith("VECTOR6") else 3 if kind_ == "VECTOR3D" else 1
                    self.controller.write_input(name, values[i] if n == 1 else values[i : i + n])
                    i += n

    def _setup_outputs(self, payload: bytes) -> None:
        if self.protocol >= 2:
            (frequency,) = struct.unpack(">d", payload[:8])
            payload = payload[8:]
        else:
            frequency = self.controller.max_frequency_hz
        names = [n for n in payload.decode().split(",") if n]
        types = [output_type(n) or "NOT_FOUND" for n in names]
        ok = "NOT_FOUND" not in types and 0 < frequency <= self.controller.max_frequency_hz + 1e-9
        recipe_id = len(self.outputs) + 1 if ok else 0
        if ok:
            self.outputs[recipe_id] = (Recipe(names, types), frequency)
        else:
            log.warning("event=output_setup_refused frequency=%s types=%s", frequency, types)
        self.send(SETUP_OUTPUTS, struct.pack(">B", recipe_id) + ",".join(types).encode())

    def _setup_inputs(self, payload: bytes) -> None:
        names = [n for n in payload.decode().split(",") if n]
        types = [input_type(n) or "NOT_FOUND" for n in names]
        in_use = self.servers.claim_inputs(self, names)
        types = ["IN_USE" if n in in_use else t for n, t in zip(names, types, strict=True)]
        ok = all(t in FORMATS for t in types)
        recipe_id = len(self.inputs) + 1 if ok else 0
        if ok:
            self.inputs[recipe_id] = Recipe(names, types)
        self.send(SETUP_INPUTS, struct.pack(">B", recipe_id) + ",".join(types).encode())

    def _stream(self) -> None:
        """Output packages at each recipe's frequency while started."""
        next_due: dict[int, float] = {}
        while not self.closed:
            if not self.started.wait(0.05):
                next_due.clear()
                continue
            now = time.monotonic()
            for rid in self.outputs:
                next_due.setdefault(rid, now)
            due = [rid for rid, t in next_due.items() if t <= now]
            if due:
                snapshot = self.controller.snapshot
                try:
                    for rid in due:
                        recipe, frequency = self.outputs[rid]
                        values: list = []
                        for name in recipe.names:
                            v = self.controller.output_value(name, snapshot)
                            values.extend(v if isinstance(v, (list, tuple)) else [v])
                        self.send(DATA_PACKAGE, bytes([rid]) + struct.pack(recipe.fmt, *values))
                        next_due[rid] += 1.0 / frequency
                        if next_due[rid] < now - 0.1:  # far behind: do not burst
                            next_due[rid] = now
                except OSError:
                    return
            wait = min(next_due.values(), default=now + 0.01) - time.monotonic()
            time.sleep(max(wait, 0.0002))


class URServers:
    """The RTDE, script and dashboard servers of one emulated controller on ``host``.

    Parameters
    ----------
    controller : URController
    host : str
        Loopback address to listen on (``127.0.0.1``; other ``127.x.y.z`` for more emulators).
    ports : (rtde, script, dashboard)
        ``ur_rtde`` uses 30004, 30003 and 29999 and cannot be told otherwise.
    """

    def __init__(
        self,
        controller: URController,
        host: str = "127.0.0.1",
        ports: tuple[int, int, int] = (RTDE_PORT, SCRIPT_PORT, DASHBOARD_PORT),
    ) -> None:
        self.controller, self.host, self.ports = controller, host, ports
        self._listeners: list[socket.socket] = []
        self._threads: list[threading.Thread] = []
        self._sessions: list[_RtdeSession] = []
        self._conns: list[socket.socket] = []
        self._claims: dict[str, _RtdeSession] = {}
        self._lock = threading.Lock()
        self._closed = False

    def start(self) -> URServers:
        for port, handler in zip(
            self.ports, (self._rtde, self._script, self._dashboard), strict=True
        ):
            listener = socket.create_server((self.host, port), reuse_port=False)
            listener.settimeout(0.2)
            self._listeners.append(listener)
            thread = threading.Thread(
                target=self._accept, args=(listener, handler), daemon=True, name=f"ur-{port}"
            )
            thread.start()
            self._threads.append(thread)
        log.info("event=ur_emulator_listening host=%s ports=%s", self.host, self.ports)
        return self

    def _accept(self, listener: socket.socket, handler) -> None:
        while not self._closed:
            try:
                conn, _ = listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.settimeout(None)
            with self._lock:
                self._conns.append(conn)
            threading.Thread(target=handler, args=(conn,), daemon=True).start()

    # RTDE --------------------------------------------------------------------------------
    def _rtde(self, conn: socket.socket) -> None:
        session = _RtdeSession(self, conn)
        with self._lock:
            self._sessions.append(session)
        session.serve()
        with self._lock:
            self._sessions.remove(session)

    def claim_inputs(self, session: _RtdeSession, names: list[str]) -> set[str]:
        """Claim input variables for ``session``; the names another client holds."""
        with self._lock:
            taken = {n for n in names if self._claims.get(n, session) is not session}
            if not taken:
                for n in names:
                    self._claims[n] = session
            return taken

    def release_inputs(self, session: _RtdeSession) -> None:
        with self._lock:
            self._claims = {n: s for n, s in self._claims.items() if s is not session}

    # script ------------------------------------------------------------------------------
    def _script(self, conn: socket.socket) -> None:
        buffer = ""
        try:
            while not self._closed:
                data = conn.recv(65536)
                if not data:
                    return
                buffer += data.decode(errors="replace")
                # A program is complete at the top-level "end" closing its "def".
                while m := re.search(r"^def\s+\w+\s*\(\s*\)\s*:.*?^end\s*$", buffer, re.M | re.S):
                    self.controller.load_program(m.group(0))
                    buffer = buffer[m.end() :]
        except OSError:
            return
        finally:
            conn.close()

    # dashboard ---------------------------------------------------------------------------
    def _dashboard(self, conn: socket.socket) -> None:
        c = self.controller
        try:
            conn.sendall(b"Connected: Universal Robots Dashboard Server\n")
            reader = conn.makefile("r", encoding="utf-8", newline="\n")
            for line in reader:
                command = line.strip()
                reply = self.dashboard_reply(command)
                conn.sendall((reply + "\n").encode())
                if command == "quit":
                    return
        except OSError:
            return
        finally:
            conn.close()
        del c

    def dashboard_reply(self, command: str) -> str:
        """The dashboard server's answer to one command line."""
        c = self.controller
        with c.lock:
            protective = c.protective_since is not None
            running = c.program_running
        lower = command.lower()
        replies = {
            "polyscopeversion": c.polyscope,
            "get serial number": "20235500001",
            "is in remote control": "true",
            "robotmode": "Robotmode: RUNNING",
            "safetymode": f"Safetymode: {'PROTECTIVE_STOP' if protective else 'NORMAL'}",
            "safetystatus": f"Safetystatus: {'PROTECTIVE_STOP' if protective else 'NORMAL'}",
            "running": f"Program running: {'true' if running else 'false'}",
            "programstate": f"{'PLAYING' if running else 'STOPPED'} "
            f"{c.program_name or '<unnamed>'}",
            "get robot model": c.model,
            "get loaded program": "No program loaded",
            "isprogramsaved": "false <unnamed>",
            "power on": "Powering on",
            "power off": "Powering off",
            "brake release": "Brake releasing",
            "close popup": "closing popup",
            "close safety popup": "closing safety popup",
            "restart safety": "Restarting safety",
            "quit": "Disconnected",
            "shutdown": "Shutting down",
        }
        if lower == "stop":
            c.stop_program("dashboard stop")
            return "Stopped"
        if lower == "unlock protective stop":
            return c.unlock_protective_stop()
        if lower in ("play", "pause") or lower.startswith("load "):
            return f"Failed to execute: {command}"
        if lower.startswith(("popup ", "addtolog ", "setuserrole ")):
            return "ok"
        return replies.get(lower, f"could not understand: '{command}'")

    # control -----------------------------------------------------------------------------
    def drop_connections(self) -> None:
        """Close every client connection (a network loss); the servers keep listening. The
        dropped sessions' input registers are free at once, for the clients' reconnection."""
        with self._lock:
            conns, self._conns = self._conns, []
            for session in self._sessions:
                session.closed = True
            self._claims.clear()
        for conn in conns:
            with contextlib.suppress(OSError):
                conn.shutdown(socket.SHUT_RDWR)
            conn.close()

    def close(self) -> None:
        self._closed = True
        for listener in self._listeners:
            listener.close()
        self.drop_connections()
        for thread in self._threads:
            thread.join(timeout=1.0)
