"""Tests for services/ports.py: free loopback ports and UR emulator addresses."""

import ipaddress
import socket

import pytest

from tmsbot.services.ports import UR_CONTROLLER_PORTS, free_loopback_host, free_port


def test_free_port_binds_on_loopback():
    port = free_port()
    with socket.create_server(("127.0.0.1", port)):
        pass


def test_free_loopback_host_has_every_ur_port_free():
    host = free_loopback_host()
    assert ipaddress.ip_address(host).is_loopback
    servers = [socket.create_server((host, port)) for port in UR_CONTROLLER_PORTS]
    for server in servers:
        server.close()


def test_free_loopback_host_gives_up_after_its_tries():
    with pytest.raises(RuntimeError, match="no loopback address with ports .* after 0 tries"):
        free_loopback_host(tries=0)
