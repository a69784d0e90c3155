"""worldmodels.ray_cluster: the address probe that makes a missing cluster an immediate, named error
(the benchmark's --executor ray and the simulators' backend="ray" both join clusters through it)."""
import socket

import pytest

from worldmodels.ray_cluster import host_port, probe


def test_addresses_are_split_into_host_and_port():
    assert host_port("127.0.0.1:6379") == ("127.0.0.1", 6379)
    assert host_port("ray://head.local:10001") == ("head.local", 10001)
    assert host_port("[::1]:6379") == ("::1", 6379)
    assert host_port("auto") is None and host_port("local") is None  # resolved by Ray itself
    for bad in ("nohost", "head:port", "ray://head"):  # Ray fails on each, later and less clearly
        with pytest.raises(ValueError, match=f"got '{bad}'"):
            host_port(bad)


def test_a_closed_port_is_refused_naming_the_address_and_an_open_one_passes():
    with socket.socket() as server:  # a port that listens: the probe lets it through
        server.bind(("127.0.0.1", 0))
        server.listen()
        port = server.getsockname()[1]
        probe(f"127.0.0.1:{port}", timeout_s=5)
    with pytest.raises(ConnectionError, match=f"no Ray cluster answers at '127.0.0.1:{port}'"):
        probe(f"127.0.0.1:{port}", timeout_s=5)  # closed now
