"""Opening and closing Zenoh sessions the way every wamqp process does.

Defaults: loopback only, multicast scouting **off** (nothing leaves the machine
unless asked). The daemon is a ``peer`` that *listens* (``service.listen`` in the
config, ``tcp/127.0.0.1:7447`` by default); bridges and command-line clients are
``client`` sessions that *connect* to the same endpoints. ``--listen``, ``--connect``
and ``--zenoh-config FILE`` (any Zenoh JSON5 configuration: routers, TLS, access
control) override the defaults; the file is loaded first and the command-line
endpoints are applied on top of it.

Every process closes its session explicitly with :func:`close_session`: an open
callback subscriber can otherwise keep the interpreter from exiting.
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import json5
import zenoh

log = logging.getLogger(__name__)

Mode = Literal["peer", "client", "router"]

#: Zenoh transport lease wamqp sets [ms] (Zenoh's default is 10 000 ms): a peer that
#: sends nothing (not even a keep-alive) for this long is declared gone, its
#: liveliness tokens with it. With :data:`KEEP_ALIVE_DIVISOR` keep-alives go out every
#: ``LEASE_MS / 4`` = 125 ms, so a frozen bridge (SIGSTOP) is detected in ≈ 0.5 s on
#: loopback (docs/protocol.md, docs/hardening.md).
LEASE_MS = 500
#: ``transport/link/tx/keep_alive``: keep-alives per lease period (Zenoh's default, 4).
KEEP_ALIVE_DIVISOR = 4
#: Where a Zenoh config sets the transport lease.
LEASE_KEY = "transport/link/tx/lease"
#: Link protocols that encrypt and authenticate (TLS, QUIC's TLS 1.3).
TLS_PROTOCOLS = ("tls", "quic")


@dataclass
class SessionOptions:
    """Where and how to open a session.

    ``listen``/``connect`` are Zenoh endpoints (``tcp/127.0.0.1:7447``); an empty list
    leaves the corresponding setting to the config file (or Zenoh's default).
    ``connect_timeout_s`` is how long a ``client`` keeps retrying to reach a listener
    that is not up yet.
    """

    mode: Mode = "peer"
    listen: list[str] = field(default_factory=list)
    connect: list[str] = field(default_factory=list)
    config_file: str | None = None
    connect_timeout_s: float = 10.0
    lease_ms: int = LEASE_MS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--listen``, ``--connect``, ``--zenoh-config`` to a command-line parser."""
    g = parser.add_argument_group("zenoh")
    g.add_argument(
        "--listen", action="append", default=None, metavar="ENDPOINT",
        help="Zenoh endpoint to listen on (repeatable), e.g. tcp/127.0.0.1:7447",
    )
    g.add_argument(
        "--connect", action="append", default=None, metavar="ENDPOINT",
        help="Zenoh endpoint to connect to (repeatable)",
    )
    g.add_argument(
        "--zenoh-config", default=None, metavar="FILE",
        help="Zenoh JSON5 config file (routers, TLS, access control); CLI endpoints override it",
    )


def options_from_args(
    args: argparse.Namespace,
    mode: Mode,
    default_endpoints: Sequence[str],
    connect_timeout_s: float = 10.0,
) -> SessionOptions:
    """Build :class:`SessionOptions` from parsed CLI arguments.

    A listening process (``mode="peer"`` daemon) uses ``default_endpoints`` as its
    listen endpoints; a connecting one (``client``) connects to them. With a Zenoh
    config file and no explicit endpoints, the file decides.
    """
    listen = list(args.listen or [])
    connect = list(args.connect or [])
    if not args.zenoh_config and not listen and not connect:
        if mode == "client":
            connect = list(default_endpoints)
        else:
            listen = list(default_endpoints)
    return SessionOptions(
        mode=mode, listen=listen, connect=connect, config_file=args.zenoh_config,
        connect_timeout_s=connect_timeout_s,
    )


def build_config(opts: SessionOptions) -> zenoh.Config:
    """The Zenoh config for ``opts`` (file first, then our overrides)."""
    if opts.config_file:
        path = Path(opts.config_file)
        if not path.is_file():
            raise FileNotFoundError(f"--zenoh-config: no such file {path}")
        conf = zenoh.Config.from_file(str(path))
        mode_in_file = _get_json(conf, "mode")
        if mode_in_file is None:
            conf.insert_json5("mode", json.dumps(opts.mode))
    else:
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(opts.mode))
        conf.insert_json5("scouting/multicast/enabled", "false")
        # Loopback-only by default: do not gossip other locators either.
        conf.insert_json5("scouting/gossip/enabled", "false")
    # A short transport lease, so that a frozen peer's liveliness tokens go away in
    # well under a second; a config file that sets its own lease keeps it (any value,
    # Zenoh's default 10 000 ms included).
    if not (opts.config_file and file_sets(opts.config_file, LEASE_KEY)):
        conf.insert_json5(LEASE_KEY, json.dumps(int(opts.lease_ms)))
        conf.insert_json5("transport/link/tx/keep_alive", json.dumps(KEEP_ALIVE_DIVISOR))
    if opts.listen:
        conf.insert_json5("listen/endpoints", json.dumps(opts.listen))
    if opts.connect:
        conf.insert_json5("connect/endpoints", json.dumps(opts.connect))
    return conf


def file_sets(path: str | Path, key: str) -> bool:
    """True when the Zenoh JSON5 file at ``path`` itself sets ``key`` (``a/b/c``).

    Read from the file's text, not from a loaded :class:`zenoh.Config`: that one holds
    Zenoh's defaults for every unset key, so a value the user wrote that equals the
    default could not be told from no value at all.
    """
    node: object = json5.loads(Path(path).read_text(encoding="utf-8"))
    for part in key.split("/"):
        if not isinstance(node, dict) or part not in node:
            return False
        node = node[part]
    return True


def listen_endpoints(conf: zenoh.Config) -> list[str]:
    """The endpoints ``conf`` listens on (a list, or Zenoh's per-mode ``{peer: [...]}``,
    read for the config's own ``mode``)."""
    value = _get_json(conf, "listen/endpoints")
    if isinstance(value, dict):
        value = value.get(str(_get_json(conf, "mode") or "peer"), [])
    return [str(v) for v in value] if isinstance(value, list) else []


def _endpoint_host(endpoint: str) -> tuple[str, str]:
    """``tcp/127.0.0.1:7447?x=y#z`` → ``("tcp", "127.0.0.1")``; ``[::1]:7447`` → ``"::1"``."""
    proto, _, rest = endpoint.partition("/")
    address = rest.split("?", 1)[0].split("#", 1)[0]
    if address.startswith("["):
        host = address[1:].split("]", 1)[0]
    else:
        host = address.rsplit(":", 1)[0] if ":" in address else address
    return proto.lower(), host


def is_loopback_endpoint(endpoint: str) -> bool:
    """True when ``endpoint`` can only be reached from this machine.

    Loopback addresses (``127.0.0.0/8``, ``::1``), ``localhost`` and local-socket
    protocols (``unixsock-stream``, ``unixpipe``) are local; ``0.0.0.0``/``[::]``
    (every interface), other addresses and host names are not.
    """
    proto, host = _endpoint_host(endpoint)
    if proto.startswith("unix"):
        return True
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name other than localhost: may resolve to anything


def insecure_listen_endpoints(endpoints: Sequence[str]) -> list[str]:
    """Endpoints in ``endpoints`` that others can reach **without TLS**.

    A non-loopback listener speaking plain ``tcp``/``udp``/``ws`` lets anyone who
    reaches the port publish ``…/cmd`` (joint velocities) or send goals: the daemon
    warns loudly about each of these (docs/security.md).
    """
    return [ep for ep in endpoints
            if not is_loopback_endpoint(ep) and _endpoint_host(ep)[0] not in TLS_PROTOCOLS]


def _get_json(conf: zenoh.Config, key: str) -> object | None:
    try:
        value = conf.get_json(key)
    except Exception:  # zenoh raises for unknown or unset keys
        return None
    return json.loads(value) if isinstance(value, str) else value


def open_session(opts: SessionOptions) -> zenoh.Session:
    """Open a session; a ``client`` retries until ``connect_timeout_s`` has passed.

    Raises ``zenoh.ZError`` when no listener could be reached in time.
    """
    deadline = time.monotonic() + opts.connect_timeout_s
    attempt = 0
    while True:
        attempt += 1
        try:
            session = zenoh.open(build_config(opts))
        except zenoh.ZError as err:
            if opts.mode != "client" or time.monotonic() >= deadline:
                raise
            if attempt == 1:
                log.info("waiting for a Zenoh listener at %s (%s)", opts.connect, err)
            time.sleep(0.1)
            continue
        log.info(
            "zenoh session %s open (mode=%s, listen=%s, connect=%s, config=%s)",
            session.zid(), opts.mode, opts.listen, opts.connect, opts.config_file,
        )
        return session


def close_session(session: zenoh.Session | None, *entities: object) -> None:
    """Undeclare ``entities`` (subscribers, queryables, tokens, publishers), then close.

    Never raises: shutdown paths must run to the end.
    """
    for ent in entities:
        if ent is None:
            continue
        try:
            ent.undeclare()  # type: ignore[attr-defined]
        except Exception as err:
            log.debug("undeclare %r failed: %s", ent, err)
    if session is None:
        return
    try:
        if not session.is_closed():
            session.close()
    except Exception as err:
        log.warning("closing the zenoh session failed: %s", err)
