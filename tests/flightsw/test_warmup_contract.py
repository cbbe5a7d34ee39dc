"""The warm-up's contract (flightsw/warmup.py): each task warms itself through its own module,
and the warm-up reaches into no other module's private parts; its link endpoint sends nothing."""
from __future__ import annotations

import ast
import dataclasses
import socket
from pathlib import Path

import flightsw.warmup
from flightsw.config import FlightConfig
from flightsw.link.auth import Key, KeyRing
from flightsw.link.udp import FlightEndpoint


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def test_the_warm_up_imports_and_touches_nothing_private():
    tree = ast.parse(Path(flightsw.warmup.__file__).read_text())
    own = {n.name for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))}
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            found += [f"from {node.module} import {a.name}" for a in node.names if _private(a.name)]
        elif isinstance(node, ast.Attribute) and _private(node.attr) and node.attr not in own:
            found.append(f"line {node.lineno}: .{node.attr}")
    assert found == []


def test_a_discarding_endpoint_sends_nothing_and_counts_each_send_as_failed():
    ground = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ground.bind(("127.0.0.1", 0))
    ground.settimeout(0.3)
    lc = dataclasses.replace(FlightConfig().link, bind_host="127.0.0.1", bind_port=0,
                             ground_host="127.0.0.1", ground_port=ground.getsockname()[1])
    ep = FlightEndpoint(lc, KeyRing(Key(key_id=1, secret=bytes(32)), source="<test>"))
    try:
        assert ep.send_telemetry()                       # the ordinary endpoint sends
        assert len(ground.recv(4096)) > 0
        ep.discard_sends()
        for _ in range(3):
            assert not ep.send_telemetry()
        c = ep.counters()
        assert (c["tx_sent"], c["tx_errors"]) == (1, 3)
        try:
            got = ground.recv(4096)
        except socket.timeout:
            got = None
        assert got is None
    finally:
        ep.close()
        ground.close()
