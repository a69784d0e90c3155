"""Joining or starting the Ray cluster, once for every Ray user of the project (the benchmark's
``--executor ray`` and the simulators' ``backend="ray"``).

``ray.init(address="host:port")`` keeps retrying an address where nothing listens (more than three
minutes with ray 2.x); :func:`ensure_ray` first opens a TCP connection to the address (the argument, or the
RAY_ADDRESS variable ``ray.init`` would read, or for "auto" the address Ray's own lookup finds: the last ``ray start``'s
address file, which a head killed without ``ray stop`` leaves behind) and fails within ``probe_timeout_s`` with an
error that names it.
Workers (tasks, actors) that ask for more than the cluster has wait for ever too: :func:`check_cluster_holds`
refuses them first.
"""
from __future__ import annotations

import os
import socket

PROBE_TIMEOUT_S = 10.0


RESOLVED_BY_RAY = ("auto", "local")  # the cluster ray.init finds from the environment; a new local one


def host_port(address: str) -> tuple[str, int] | None:
    """(host, port) of "host:port" or "ray://host:port"; None for the addresses Ray resolves itself
    (``RESOLVED_BY_RAY``); ValueError naming ``address`` for anything else (ray.init fails on it later,
    less clearly)."""
    if address in RESOLVED_BY_RAY:
        return None
    rest = address.split("://", 1)[1] if address.startswith("ray://") else address
    host, sep, port = rest.rpartition(":")
    if not sep or not port.isdigit():
        raise ValueError(f"a Ray address is HOST:PORT, ray://HOST:PORT, auto or local, got {address!r}")
    return host.strip("[]") or "127.0.0.1", int(port)


def probe(address: str, timeout_s: float = PROBE_TIMEOUT_S, source: str = "ray_address") -> None:
    """Raise ConnectionError naming ``address`` and where it came from (``source``: the ray_address argument or
    the RAY_ADDRESS variable) unless a TCP connection to it opens within ``timeout_s`` (ValueError, naming the
    source too, for an address that is none of ``host_port``'s forms)."""
    try:
        target = host_port(address)
    except ValueError as err:
        raise ValueError(f"{source}: {err}") from None
    if target is None:
        return
    try:
        socket.create_connection(target, timeout=timeout_s).close()
    except OSError as err:
        drop = "unset RAY_ADDRESS" if source.startswith("RAY_ADDRESS") else "leave the address out"
        stale = (" (the address a `ray start` left in its address file, whose head is gone: `ray stop` forgets it)"
                 if source.endswith(AUTO_SOURCE) else "")
        raise ConnectionError(f"{source}: no Ray cluster answers at {address!r}{stale} ({err}); start one with "
                              f"`ray start --head` or {drop} to start a local cluster") from err


def cluster_to_join(address: str | None) -> tuple[str, str] | None:
    """(the address ``ensure_ray(address)`` joins, where it came from): the RAY_ADDRESS variable when it is set
    and ``address`` is None or "auto" (``ray.init`` reads it then), else ``address``; "auto" (either of them) is
    replaced by the address Ray's lookup finds (``found_by_ray``). None when it starts a new local cluster
    (``address`` "local", or None without the variable)."""
    if address == "local":
        return None
    variable = os.environ.get("RAY_ADDRESS")
    if variable and address in (None, "auto"):
        chosen = variable, "RAY_ADDRESS"
    elif address is None:
        return None
    else:
        chosen = address, "ray_address"
    return found_by_ray(chosen[1]) if chosen[0] == "auto" else chosen


AUTO_SOURCE = "'auto', as Ray resolves it"  # the end of found_by_ray's source


def found_by_ray(source: str) -> tuple[str, str]:
    """(the cluster ``ray.init(address="auto")`` joins, ``source`` + AUTO_SOURCE): the one whose address the last
    ``ray start`` on this machine wrote into RAY_TMPDIR/ray/ray_current_cluster (a dead head's too: a head killed
    without ``ray stop`` leaves it, and ray.init retries it for minutes), or a running one, found as Ray finds it
    (``canonicalize_bootstrap_address``, private to Ray but in it since 1.x). ConnectionError naming ``source``
    where Ray finds none."""
    import_ray()
    from ray._private.services import canonicalize_bootstrap_address

    try:
        return canonicalize_bootstrap_address("auto"), f"{source} {AUTO_SOURCE}"
    except ConnectionError as err:
        raise ConnectionError(f"{source} 'auto': {err}") from None


def probe_cluster_to_join(address: str | None, timeout_s: float = PROBE_TIMEOUT_S) -> None:
    """``probe`` the cluster ``ensure_ray(address)`` would join, if any (for a command line to refuse a dead
    address before its long work starts; ensure_ray probes it again)."""
    target = cluster_to_join(address)
    if target is not None:
        probe(target[0], timeout_s, source=target[1])


def import_ray():
    """The ray module, or a RuntimeError that names the extra to install."""
    try:
        import ray
    except ImportError as err:
        raise RuntimeError("Ray is needed here (the ray extra): pip install -e '.[ray]'") from err
    return ray


class ClusterTooSmallError(RuntimeError):
    """The Ray cluster has less of a resource than the workers asked for need in all (they would stay
    pending for ever)."""


def check_cluster_holds(ray, options: dict, count: int, what: str) -> None:
    """ClusterTooSmallError naming each short resource when ``count`` ``what`` (e.g. "Meta-World actors")
    with these ``ray.remote`` options (num_cpus, default 1; num_gpus; resources) need more of it than
    the cluster has. A cluster that grows later (an autoscaler, nodes still joining) is judged as it is now."""
    need = {"CPU": options.get("num_cpus", 1), "GPU": options.get("num_gpus", 0), **(options.get("resources") or {})}
    have = ray.cluster_resources()
    short = [f"{count} x {amount:g} {name} > the cluster's {have.get(name, 0):g}"
             for name, amount in need.items() if amount and count * amount > have.get(name, 0)]
    if short:
        raise ClusterTooSmallError(f"the Ray cluster cannot hold {count} {what}: {'; '.join(short)} (ask for fewer "
                                   "or for less each, or join a larger cluster)")


def ensure_ray(address: str | None = None, num_cpus: int | None = None, probe_timeout_s: float = PROBE_TIMEOUT_S):
    """(the ray module, whether this call started the cluster). Uses a cluster already initialised in
    this process; else joins ``address`` or, without one, the cluster the RAY_ADDRESS variable names (each probed
    first: ``ray.init`` retries a dead address for minutes), or starts a new local one with ``num_cpus`` CPUs (for
    ``address="local"`` too; never the one a ``ray start`` left its address for: ``address="auto"`` joins that, probed
    too).
    ``num_cpus`` with a cluster to join is a ValueError naming both, before anything starts (that cluster has its
    own CPUs; ray.init refuses the pair too)."""
    if num_cpus is not None and (target := cluster_to_join(address)) is not None:
        raise ValueError(f"num_cpus={num_cpus}: only for a local cluster this call starts, but it joins "
                         f"{target[0]!r} ({target[1]}), whose CPUs are its own")
    ray = import_ray()
    if ray.is_initialized():  # before the cluster to join is looked up: "auto" may find no head on this machine
        return ray, False     # (a cluster initialised through Ray Client)
    target = cluster_to_join(address)
    kwargs = {"include_dashboard": False, "log_to_driver": False}
    if target is not None:
        probe(target[0], probe_timeout_s, source=target[1])
        ray.init(address=target[0], **kwargs)
        return ray, False
    # "local" without an address too: ray.init() alone joins the cluster whose address a `ray start` on this machine
    # left in RAY_TMPDIR/ray/ray_current_cluster, and retries it for minutes when that head has died
    ray.init(address="local", num_cpus=num_cpus, **kwargs)
    return ray, True
