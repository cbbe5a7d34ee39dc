"""Free loopback ports, asked of the kernel (bind to port 0): for the ground's SIL runs, the
campaign's workers, the benchmarks and the tests (one definition, ``duplicates`` item 7)."""
from __future__ import annotations

import socket


def _free_port(kind: int, host: str) -> int:
    s = socket.socket(socket.AF_INET, kind)
    try:
        s.bind((host, 0))
        return s.getsockname()[1]
    finally:
        s.close()


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port nobody holds on ``host`` right now (another process may take it later)."""
    return _free_port(socket.SOCK_DGRAM, host)


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port nobody holds on ``host`` right now (another process may take it later)."""
    return _free_port(socket.SOCK_STREAM, host)
