"""The local head's ports: all distinct and bindable, so its components never collide."""

import socket

from talon.train.head import free_ports


def test_free_ports_are_distinct_and_free():
    ports = free_ports(64)
    assert len(set(ports)) == 64
    for port in ports[:8]:
        with socket.socket() as s:
            s.bind(("127.0.0.1", port))  # raises if the port were taken
