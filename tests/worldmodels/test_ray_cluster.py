"""worldmodels.ray_cluster: the address probe that makes a missing cluster an immediate, named error
(the benchmark's --executor ray and the simulators' backend="ray" both join clusters through it)."""
import os
import socket
import subprocess
import sys

import pytest

from tests.helpers.paths import ROOT
from worldmodels.ray_cluster import cluster_to_join, ensure_ray, host_port, probe, probe_cluster_to_join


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


def test_the_cluster_to_join_is_the_address_else_the_ray_address_variable(monkeypatch):
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    assert cluster_to_join(None) is None and cluster_to_join("local") is None  # a new local cluster
    monkeypatch.setenv("RAY_ADDRESS", "head:6379")  # ray.init reads it when the address is None or "auto"
    assert cluster_to_join(None) == cluster_to_join("auto") == ("head:6379", "RAY_ADDRESS")
    assert cluster_to_join("other:6379") == ("other:6379", "ray_address")
    assert cluster_to_join("local") is None  # whatever the variable says


def test_auto_is_the_cluster_ray_finds_and_a_dead_heads_address_is_refused_at_once_naming_it(no_other_ray_cluster,
                                                                                              monkeypatch):
    """``ray.init(address="auto")`` joins the address that the last ``ray start`` wrote, and retries it for minutes
    when that head was killed without ``ray stop`` (a real head killed with SIGKILL: still retrying at 90 s,
    docs/scale.md); ``probe_cluster_to_join`` (a run's check before its policy trains) and ``ensure_ray`` probe the
    address Ray finds (planted: "auto" left to Ray -> no ConnectionError). Without a file or a running head, Ray's
    own error, naming the option."""
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        port = server.getsockname()[1]  # bound, never listening: refused
        no_other_ray_cluster.write_text(f"127.0.0.1:{port}")
        address, source = cluster_to_join("auto")
        assert address.endswith(f":{port}") and source == "ray_address 'auto', as Ray resolves it"
        with pytest.raises(ConnectionError, match=rf"ray_address 'auto', as Ray resolves it: no Ray cluster answers "
                                                  rf"at '[\d.]+:{port}' \(the address a `ray start` left.*`ray stop`"):
            probe_cluster_to_join("auto", timeout_s=5)
        monkeypatch.setenv("RAY_ADDRESS", "auto")  # the variable's "auto" is Ray's lookup too
        with pytest.raises(ConnectionError, match=rf"RAY_ADDRESS 'auto', as Ray resolves it: .*:{port}'.*"
                                                  "unset RAY_ADDRESS"):
            probe_cluster_to_join(None, timeout_s=5)
    no_other_ray_cluster.unlink()
    with pytest.raises(ConnectionError, match="RAY_ADDRESS 'auto': Could not find any running Ray instance"):
        cluster_to_join("auto")


def test_num_cpus_for_a_cluster_to_join_is_refused_naming_both(monkeypatch):
    """A joined cluster has its own CPUs: ``num_cpus`` was dropped there without a word (Ray itself refuses the
    pair); refused before Ray is imported or probed (a port nothing listens on would be probed for 10 s)."""
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    with pytest.raises(ValueError, match=r"num_cpus=2: .* joins '127.0.0.1:1' \(ray_address\)"):
        ensure_ray("127.0.0.1:1", num_cpus=2)
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:1")
    with pytest.raises(ValueError, match=r"num_cpus=2: .* joins '127.0.0.1:1' \(RAY_ADDRESS\)"):
        ensure_ray(num_cpus=2)


def test_ensure_ray_refuses_a_dead_ray_address_variable_at_once_naming_it():
    """Without an address ``ray.init()`` joins the cluster RAY_ADDRESS names and retries a dead one for minutes (a
    closed port: still waiting after 80 s); ensure_ray probes it first. A subprocess (this worker may hold Ray
    already); its 60-s limit tells the probe from none (planted: the variable not probed -> TimeoutExpired)."""
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        port = server.getsockname()[1]  # bound, never listening: refused
        res = subprocess.run([sys.executable, "-c", "from worldmodels.ray_cluster import ensure_ray; ensure_ray()"],
                             cwd=ROOT, capture_output=True, text=True, timeout=60,
                             env={**os.environ, "RAY_ADDRESS": f"127.0.0.1:{port}"})
    assert res.returncode != 0
    assert f"RAY_ADDRESS: no Ray cluster answers at '127.0.0.1:{port}'" in res.stderr, res.stderr[-2000:]
    assert "unset RAY_ADDRESS" in res.stderr
