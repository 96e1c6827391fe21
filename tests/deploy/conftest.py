"""A secured router as the lab runs it: the generated config, fresh passwords, its own port."""

from __future__ import annotations

import socket
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh

from tmsbot.services.bus_config import BusSettings, zenoh_config
from tmsbot.services.security.acl import Layout, router_config
from tmsbot.services.security.lab import new_passwords, write_json5, write_secrets

from support import Processes, free_port, wait_until


@dataclass
class SecuredRouter:
    port: int
    passwords: dict[str, str]
    config: Path
    secrets: Path
    log: Path

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def session(self, user: str | None, password: str | None = None) -> zenoh.Session:
        """A raw zenoh client session as ``user`` (its own password unless one is given)."""
        if user is not None and password is None:
            password = self.passwords[user]
        settings = BusSettings(
            mode="client",
            connect=[self.endpoint],
            listen=[],
            multicast_scouting=False,
            user=user,
            password=password,
        )
        return zenoh.open(zenoh_config(settings))

    def env(self, user: str) -> dict[str, str]:
        """Environment of a ``tmsbot run`` process logging in as ``user``."""
        return {
            "TMSBOT_BUS_MODE": "client",
            "TMSBOT_BUS_CONNECT": f'["{self.endpoint}"]',
            "TMSBOT_BUS_LISTEN": "[]",
            "TMSBOT_BUS_USER": user,
            "TMSBOT_BUS_PASSWORD": self.passwords[user],
        }


def start_secured_router(processes: Processes, folder: Path) -> SecuredRouter:
    port = free_port()
    passwords = new_passwords()
    write_secrets(folder / "secrets", passwords)
    layout = Layout(port=port, users_file=str(folder / "secrets" / "users.txt"))
    config = write_json5(folder / "router.json5", router_config(layout, tls=False))
    log = folder / "router.log"
    processes.tmsbot("router", "-c", str(config), stdout=log.open("w"))

    def listening() -> bool:
        with socket.socket() as s:
            return s.connect_ex(("127.0.0.1", port)) == 0

    assert wait_until(listening, 15), f"secured router did not start: {log.read_text()}"
    return SecuredRouter(port, passwords, config, folder / "secrets", log)


@pytest.fixture(scope="module")
def secured_router(tmp_path_factory) -> Iterator[SecuredRouter]:
    """One secured router for a test module (the generated config, fresh passwords)."""
    procs = Processes()
    try:
        yield start_secured_router(procs, tmp_path_factory.mktemp("secured"))
    finally:
        procs.reap()


@dataclass
class TlsRouter:
    """A router on the lab's TLS config (certs for 127.0.0.1), and TLS client sessions."""

    layout: Layout
    passwords: dict[str, str]
    certs: Path
    log: Path

    def client_config(self, host: str | None, user: str | None) -> zenoh.Config:
        import json

        from tmsbot.services.security.acl import client_config

        conf = zenoh.Config.from_json5(json.dumps(client_config(self.layout, host)))
        if user is not None:
            credentials = {"user": user, "password": self.passwords[user]}
            conf.insert_json5("transport/auth/usrpwd", json.dumps(credentials))
        return conf

    def session(self, host: str, user: str) -> zenoh.Session:
        return zenoh.open(self.client_config(host, user))


def make_certs(folder: Path, router_ip: str = "127.0.0.1") -> Path:
    from tmsbot.services.security.certs import Host, make_lab

    make_lab(folder, [Host("robot-pc", router_ip), Host("camera-pc", "127.0.0.2")])
    return folder


def start_tls_router(processes: Processes, folder: Path, certs: Path) -> TlsRouter:
    port = free_port()
    passwords = new_passwords()
    write_secrets(folder / "secrets", passwords)
    layout = Layout(
        router_address="127.0.0.1",
        port=port,
        users_file=str(folder / "secrets" / "users.txt"),
        certs_dir=str(certs),
    )
    config = write_json5(folder / "router-tls.json5", router_config(layout, tls=True))
    log = folder / "router.log"
    processes.tmsbot("router", "-c", str(config), stdout=log.open("w"))

    def listening() -> bool:
        with socket.socket() as s:
            return s.connect_ex(("127.0.0.1", port)) == 0

    assert wait_until(listening, 15), f"TLS router did not start: {log.read_text()}"
    return TlsRouter(layout, passwords, certs, log)


@pytest.fixture(scope="module")
def tls_router(tmp_path_factory) -> Iterator[TlsRouter]:
    """One router on the lab's TLS config, certificates from ``tmsbot certs`` (openssl)."""
    import shutil

    if shutil.which("openssl") is None:
        pytest.skip("the openssl command is needed to make certificates")
    folder = tmp_path_factory.mktemp("tls")
    certs = make_certs(folder / "certs")
    procs = Processes()
    try:
        yield start_tls_router(procs, folder, certs)
    finally:
        procs.reap()
