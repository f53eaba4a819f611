"""Scale-out on Ray (the optional extra ``pip install -e '.[ray]'``): test episodes as Ray actor
tasks (:class:`RayEpisodes`) and collection shards as Ray tasks (:func:`collect_shards_on_ray`).

Nothing else in the package imports Ray: without it every command runs as a local program, and
``--ray`` says how to install it. :func:`connect` joins or starts a cluster:

- ``None`` or ``"local"``: start a Ray instance on this machine (stopped again at the end);
- ``"auto"``: join the cluster a ``ray start --head`` on this machine runs;
- ``"HOST:PORT"`` (or ``"ray://HOST:PORT"``, Ray Client): join that cluster's head. The address
  is first tried with a plain TCP connection (3 s), so an unreachable one fails in seconds with
  a message naming it rather than after Ray's own minute-long retries.
"""

from __future__ import annotations

import socket
from collections.abc import Iterator
from contextlib import contextmanager

INSTALL_HINT = "pip install -e '.[ray]' in a checkout (or pip install 'ray>=2.9')"
CONNECT_TIMEOUT_S = 3.0  # how long an address's head may take to accept a TCP connection


def require_ray():
    """The ``ray`` module, or an ImportError that says how to install it."""
    try:
        import ray
    except ImportError:
        raise ImportError(f"--ray needs Ray, which is not installed here; install the extra: {INSTALL_HINT}") \
            from None
    return ray


def check_reachable(address: str) -> None:
    """Raise ConnectionError naming ``address`` unless its host accepts a TCP connection."""
    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        raise ValueError(f"--ray {address!r}: give HOST:PORT (the address `ray start --head` prints), 'auto' to "
                         "join a cluster on this machine, or no address for a local one")
    try:
        socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as error:
        raise ConnectionError(f"--ray {address}: cannot reach the Ray head at {host}:{port} ({error}); is the "
                              "cluster running there (`ray start --head` prints its address)?") from None


@contextmanager
def connect(address: str | None = None, num_cpus: int | None = None) -> Iterator:
    """Ray connected to ``address`` (see the module doc) for the ``with`` block; a Ray instance
    this call started (``num_cpus``: its CPUs, default all) is shut down at the end. Already
    connected (``ray.init`` called by the program), the connection is used as it is."""
    ray = require_ray()
    if ray.is_initialized():
        yield ray
        return
    if address in (None, "local"):
        ray.init(num_cpus=num_cpus, include_dashboard=False)
    elif address == "auto":
        try:
            ray.init(address="auto")
        except ConnectionError as error:
            raise ConnectionError(f"--ray auto: no running Ray cluster on this machine ({error}); start one with "
                                  "`ray start --head`, or give --ray without an address for a local one") from None
    else:
        check_reachable(address)
        ray.init(address=address)
    try:
        yield ray
    finally:
        ray.shutdown()


from voila.cluster.collection import collect_shards_on_ray  # noqa: E402
from voila.cluster.episodes import RayEpisodes  # noqa: E402

__all__ = ["RayEpisodes", "collect_shards_on_ray", "connect", "require_ray"]
