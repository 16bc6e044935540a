"""The secure Zenoh deployment: mutual TLS and the certificate-CN access control.

Every test runs real Zenoh sessions on loopback (127.0.0.1, a fresh TCP port per test,
multicast and gossip scouting off in every config). A stand-in "daemon" session opened from
``config/zenoh/secure-daemon.json5`` plays the hub: it serves ``wamqp/wam/goal`` (reply
``accepted``) and ``wamqp/wam/status`` (reply ``idle``) and subscribes to ``state`` and
``cmd``. Clients open the shipped ``secure-client.json5`` / ``secure-bridge.json5`` rendered
onto a temporary certificate directory, with a different certificate where a test needs
another identity. Each "is denied" check is paired with an allowed action over the same hub
that must get through, so a broken hub cannot pass as a secure one. Every session is
closed in ``finally``.

Waits: a message that should arrive is waited for (generous bound, ``ARRIVE_S``). That a
forbidden message did *not* arrive is judged after a **barrier**, not a sleep: the
sender's session then makes an allowed status query, and its reply comes back over the
same link after the hub has processed everything that session sent before (and after
the hub has queued to it anything routed its way before). Only a denied *query* waits
out a short timeout (``DENIED_WAIT_S``) — and its verdict is the hub's record of the
queries it got, not the empty reply.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
import re
import stat
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from wamqp.service import certs
from wamqp.service.certs import CertError, make_certs, render_zenoh_config
from wamqp.service.launch import loopback_endpoint

pytestmark = pytest.mark.timeout(300)

CONFIG_DIR = Path(__file__).resolve().parents[1] / "config" / "zenoh"
DAEMON_CFG = CONFIG_DIR / "secure-daemon.json5"
BRIDGE_CFG = CONFIG_DIR / "secure-bridge.json5"
CLIENT_CFG = CONFIG_DIR / "secure-client.json5"

KE_GOAL = "wamqp/wam/goal"
KE_STATUS = "wamqp/wam/status"
KE_STATE = "wamqp/wam/state"
KE_CMD = "wamqp/wam/cmd"

#: Client connect timeout in tests: a refused client gives up instead of retrying.
CONNECT_TIMEOUT_MS = 1000
#: Bound of a wait for a message that *should* arrive [s] (only reached on failure).
ARRIVE_S = 60.0
#: Bound of an allowed query's wait for its replies [s] (it returns once answered).
REPLY_S = 60.0
#: How long a query the ACL denies waits for replies that cannot come [s].
DENIED_WAIT_S = 2.0


# ---------------------------------------------------------------------------------------------
# certificates


@pytest.fixture(scope="module")
def cert_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A CA plus daemon/bridge/operator certificates, made once for the module."""
    out = tmp_path_factory.mktemp("certs")
    make_certs(out)
    return out


def _self_signed(out_dir: Path, common_name: str) -> Path:
    """Write a self-signed (not CA-issued) cert+key named like a real role, plus the real CA.

    The client trusts the genuine ``ca.pem`` (so *it* accepts the daemon); only its own
    identity is forged, which is the attack mTLS must stop.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])
    now = dt.datetime.now(dt.UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=1))
        .add_extension(
            x509.SubjectAlternativeName(
                [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
            ),
            critical=False,
        )
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.CLIENT_AUTH, ExtendedKeyUsageOID.SERVER_AUTH]
            ),
            critical=False,
        )
        .sign(key, hashes.SHA256())
    )
    (out_dir / f"{common_name}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    (out_dir / f"{common_name}-key.pem").write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )
    )
    return out_dir


@pytest.fixture(scope="module")
def rogue_dir(cert_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A directory laid out like ``cert_dir`` whose ``operator`` cert is self-signed."""
    out = _self_signed(tmp_path_factory.mktemp("rogue"), "operator")
    (out / "ca.pem").write_bytes((cert_dir / "ca.pem").read_bytes())
    return out


def _load(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def test_make_certs_roles_signed_by_ca_with_loopback_san(tmp_path: Path) -> None:
    files = make_certs(tmp_path / "c", days=3)
    ca = _load(files["ca"])
    assert set(files) == {
        "ca", "ca-key", "daemon", "daemon-key", "bridge", "bridge-key", "operator", "operator-key"
    }  # fmt: skip
    for role in ("daemon", "bridge", "operator"):
        cert = _load(files[role])
        cns = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
        assert [a.value for a in cns] == [role]
        cert.verify_directly_issued_by(ca)  # raises if not signed by this CA
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert san.get_values_for_type(x509.DNSName) == ["localhost"]
        assert san.get_values_for_type(x509.IPAddress) == [ipaddress.ip_address("127.0.0.1")]
        assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        lifetime = cert.not_valid_after_utc - cert.not_valid_before_utc
        assert dt.timedelta(days=3) <= lifetime <= dt.timedelta(days=3, minutes=10)
    for name, path in files.items():
        mode = stat.S_IMODE(os.stat(path).st_mode)
        assert mode == (0o600 if name.endswith("key") else 0o644), (name, oct(mode))


def test_make_certs_refuses_to_overwrite_unless_forced(tmp_path: Path) -> None:
    first = make_certs(tmp_path, roles=("operator",))
    before = first["operator"].read_bytes()
    with pytest.raises(CertError, match="--force"):
        make_certs(tmp_path, roles=("operator",))
    assert first["operator"].read_bytes() == before
    assert certs.main(["--out", str(tmp_path), "--role", "operator"]) == 1
    make_certs(tmp_path, roles=("operator",), force=True)
    assert first["operator"].read_bytes() != before
    with pytest.raises(CertError, match="roles"):
        make_certs(tmp_path / "x", roles=("../evil",))


def test_reissue_one_role_from_the_existing_ca(tmp_path: Path) -> None:
    first = make_certs(tmp_path / "c")
    ca_before, daemon_before = first["ca"].read_bytes(), first["daemon"].read_bytes()
    bridge_before = first["bridge"].read_bytes()
    again = make_certs(tmp_path / "c", roles=("bridge",), ca_dir=tmp_path / "c", force=True)
    assert set(again) == {"ca", "ca-key", "bridge", "bridge-key"}
    assert first["ca"].read_bytes() == ca_before  # same trust root: nothing else to redeploy
    assert first["daemon"].read_bytes() == daemon_before
    assert again["bridge"].read_bytes() != bridge_before
    _load(again["bridge"]).verify_directly_issued_by(_load(first["ca"]))
    # into another directory: the CA certificate travels along, its key does not
    other = make_certs(tmp_path / "o", roles=("operator",), ca_dir=tmp_path / "c")
    assert other["ca"].read_bytes() == ca_before and not (tmp_path / "o" / "ca-key.pem").exists()
    _load(other["operator"]).verify_directly_issued_by(_load(first["ca"]))
    with pytest.raises(CertError, match="cannot load the CA"):
        make_certs(tmp_path / "p", ca_dir=tmp_path / "missing")


def test_render_points_shipped_configs_at_cert_dir(cert_dir: Path, tmp_path: Path) -> None:
    for template in (DAEMON_CFG, BRIDGE_CFG, CLIENT_CFG):
        text = render_zenoh_config(template, cert_dir, endpoint="tls/127.0.0.1:17448")
        paths = re.findall(r'"(/[^"]+\.pem)"', text)
        assert len(paths) == 3 and all(Path(p).parent == cert_dir.resolve() for p in paths)
        assert '"certs/' not in text and "tls/127.0.0.1:7448" not in text
        config = zenoh.Config.from_json5(text)  # Zenoh itself accepts every key
        assert json.loads(config.get_json("scouting/multicast/enabled")) is False
        assert json.loads(config.get_json("transport/link/tls/enable_mtls")) is True
    shipped = zenoh.Config.from_json5(render_zenoh_config(DAEMON_CFG, cert_dir))
    assert json.loads(shipped.get_json("listen/endpoints")) == ["tls/127.0.0.1:7448"]
    with pytest.raises(CertError, match="wamqp certs --out"):
        render_zenoh_config(CLIENT_CFG, tmp_path / "empty")


# ---------------------------------------------------------------------------------------------
# live sessions


def _drain(sub: zenoh.Subscriber[zenoh.Handler[zenoh.Sample]]) -> list[str]:
    """Every payload queued on a FIFO subscriber right now."""
    out: list[str] = []
    while (sample := sub.try_recv()) is not None:
        out.append(sample.payload.to_string())
    return out


def _wait_for(
    sub: zenoh.Subscriber[zenoh.Handler[zenoh.Sample]],
    payload: str,
    timeout: float = ARRIVE_S,
    resend: Callable[[], None] | None = None,
) -> list[str]:
    """Collect payloads until ``payload`` shows up (or ``timeout``); return all collected.

    ``resend`` is called every 100 ms: a fresh subscription on a *remote* node takes a
    moment to be announced to the publisher, and samples put before that are not routed.
    """
    seen: list[str] = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if resend is not None:
            resend()
        time.sleep(0.1)
        seen += _drain(sub)
        if payload in seen:
            break
    return seen


@dataclass
class Hub:
    """The stand-in daemon: secure-daemon.json5 on a free port, plus what it has seen."""

    session: zenoh.Session
    endpoint: str
    state: zenoh.Subscriber[zenoh.Handler[zenoh.Sample]]
    cmd: zenoh.Subscriber[zenoh.Handler[zenoh.Sample]]
    goal_queries: list[str] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def goals_seen(self) -> list[str]:
        with self.lock:
            return list(self.goal_queries)


@pytest.fixture
def hub(cert_dir: Path) -> Iterator[Hub]:
    session: zenoh.Session | None = None
    endpoint = ""
    for _ in range(3):  # the free port can be taken between probe and bind: retry
        endpoint = loopback_endpoint("tls")
        config = zenoh.Config.from_json5(render_zenoh_config(DAEMON_CFG, cert_dir, endpoint))
        try:
            session = zenoh.open(config)
            break
        except zenoh.ZError:
            continue
    assert session is not None, "could not open the stand-in daemon on a free port"
    try:
        hub = Hub(
            session=session,
            endpoint=endpoint,
            state=session.declare_subscriber(KE_STATE),
            cmd=session.declare_subscriber(KE_CMD),
        )

        def on_goal(query: zenoh.Query) -> None:
            payload = query.payload.to_string() if query.payload is not None else ""
            with hub.lock:
                hub.goal_queries.append(payload)
            query.reply(KE_GOAL, "accepted")

        session.declare_queryable(KE_GOAL, on_goal)
        session.declare_queryable(KE_STATUS, lambda q: q.reply(KE_STATUS, "idle"))
        yield hub
    finally:
        session.close()


def _client_config(template: Path, cert_dir: Path, endpoint: str) -> zenoh.Config:
    config = zenoh.Config.from_json5(render_zenoh_config(template, cert_dir, endpoint))
    config.insert_json5("connect/timeout_ms", str(CONNECT_TIMEOUT_MS))
    return config


def _role_config(role: str, cert_dir: Path, endpoint: str) -> zenoh.Config:
    """secure-client.json5 with the identity of ``role`` (how any role uses the file)."""
    config = _client_config(CLIENT_CFG, cert_dir, endpoint)
    tls = "transport/link/tls"
    config.insert_json5(f"{tls}/connect_certificate", f'"{cert_dir / f"{role}.pem"}"')
    config.insert_json5(f"{tls}/connect_private_key", f'"{cert_dir / f"{role}-key.pem"}"')
    return config


class Sessions:
    """Opens client sessions and closes all of them, whatever happens in the test."""

    def __init__(self) -> None:
        self._open: list[zenoh.Session] = []

    def open(self, config: zenoh.Config) -> zenoh.Session:
        session = zenoh.open(config)
        self._open.append(session)
        return session

    def close_all(self) -> None:
        while self._open:
            self._open.pop().close()


@pytest.fixture
def sessions() -> Iterator[Sessions]:
    opened = Sessions()
    try:
        yield opened
    finally:
        opened.close_all()


def _replies(session: zenoh.Session, key: str, payload: str = "",
             timeout_s: float = REPLY_S) -> list[str]:
    out: list[str] = []
    for reply in session.get(key, payload=payload, timeout=timeout_s):
        if reply.ok is not None:
            out.append(reply.ok.payload.to_string())
    return out


def _barrier(session: zenoh.Session) -> None:
    """Return once the hub has processed everything ``session`` sent before (module
    docstring): an allowed status query, answered over the same link."""
    assert _replies(session, KE_STATUS) == ["idle"]


def test_operator_goal_is_accepted(hub: Hub, cert_dir: Path, sessions: Sessions) -> None:
    operator = sessions.open(_client_config(CLIENT_CFG, cert_dir, hub.endpoint))
    assert _replies(operator, KE_GOAL, '{"id": "g1"}') == ["accepted"]
    assert hub.goals_seen() == ['{"id": "g1"}']


def test_bridge_state_reaches_daemon_and_cmd_reaches_bridge(
    hub: Hub, cert_dir: Path, sessions: Sessions
) -> None:
    bridge = sessions.open(_client_config(BRIDGE_CFG, cert_dir, hub.endpoint))
    bridge.put(KE_STATE, "q=0.1")
    assert "q=0.1" in _wait_for(hub.state, "q=0.1")

    cmd_sub = bridge.declare_subscriber(KE_CMD)
    seen = _wait_for(cmd_sub, "dq=0.2", resend=lambda: hub.session.put(KE_CMD, "dq=0.2"))
    assert "dq=0.2" in seen


def _no_cert(cert_dir: Path, endpoint: str) -> zenoh.Config:
    """A TLS client that trusts the CA but presents no certificate of its own."""
    text = render_zenoh_config(CLIENT_CFG, cert_dir, endpoint)
    text = re.sub(r'\s*connect_(certificate|private_key): "[^"]*",', "", text)
    text = text.replace("enable_mtls: true", "enable_mtls: false")
    assert "connect_certificate" not in text
    config = zenoh.Config.from_json5(text)
    config.insert_json5("connect/timeout_ms", str(CONNECT_TIMEOUT_MS))
    return config


def _plain_tcp(cert_dir: Path, endpoint: str) -> zenoh.Config:
    """A client that skips TLS altogether and speaks plain TCP to the TLS port."""
    config = _client_config(CLIENT_CFG, cert_dir, endpoint)
    config.insert_json5("connect/endpoints", f'["{endpoint.replace("tls/", "tcp/")}"]')
    config.insert_json5("transport/link/protocols", '["tcp"]')
    return config


@pytest.mark.parametrize("kind", ["no certificate", "self-signed operator cert", "plain tcp"])
def test_unauthenticated_clients_are_refused(
    kind: str, hub: Hub, cert_dir: Path, rogue_dir: Path, sessions: Sessions
) -> None:
    if kind == "no certificate":
        config = _no_cert(cert_dir, hub.endpoint)
    elif kind == "self-signed operator cert":
        config = _client_config(CLIENT_CFG, rogue_dir, hub.endpoint)
    else:
        config = _plain_tcp(cert_dir, hub.endpoint)
    start = time.monotonic()
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        sessions.open(config)
    # the connect timeout makes it give up instead of retrying forever (the bound is a
    # hang guard, far above the 1 s timeout: the refusal's speed is the machine's)
    assert time.monotonic() - start < CONNECT_TIMEOUT_MS / 1000 + 30.0
    assert hub.goals_seen() == []
    # and the hub still serves legitimate clients (the refusal was about the identity)
    operator = sessions.open(_client_config(CLIENT_CFG, cert_dir, hub.endpoint))
    assert _replies(operator, KE_GOAL) == ["accepted"]


@pytest.mark.parametrize("role", ["bridge", "daemon"])
def test_only_operator_may_send_goals(
    role: str, hub: Hub, cert_dir: Path, sessions: Sessions
) -> None:
    other = sessions.open(_role_config(role, cert_dir, hub.endpoint))
    assert _replies(other, KE_GOAL, role, timeout_s=DENIED_WAIT_S) == []
    assert _replies(other, "wamqp/wam/cancel", timeout_s=DENIED_WAIT_S) == []
    _barrier(other)  # had the hub let the goal query in, it would have recorded it by now
    operator = sessions.open(_client_config(CLIENT_CFG, cert_dir, hub.endpoint))
    assert _replies(operator, KE_GOAL, "operator") == ["accepted"]
    assert hub.goals_seen() == ["operator"]  # the forbidden query never reached the daemon


def test_only_bridge_may_publish_state_and_only_daemon_cmd(
    hub: Hub, cert_dir: Path, sessions: Sessions
) -> None:
    operator = sessions.open(_client_config(CLIENT_CFG, cert_dir, hub.endpoint))
    bridge = sessions.open(_client_config(BRIDGE_CFG, cert_dir, hub.endpoint))
    bridge_cmd = bridge.declare_subscriber(KE_CMD)
    # The daemon's own command reaching the bridge proves the cmd route is live …
    assert "cmd-from-daemon" in _wait_for(
        bridge_cmd, "cmd-from-daemon", resend=lambda: hub.session.put(KE_CMD, "cmd-from-daemon")
    )
    # … so the forged commands below are dropped by the ACL, not by routing delays.
    operator.put(KE_CMD, "cmd-from-operator")
    bridge.put(KE_CMD, "cmd-from-bridge")
    operator.put(KE_STATE, "state-from-operator")
    bridge.put(KE_STATE, "state-from-bridge")  # positive control, sent last
    state_seen = _wait_for(hub.state, "state-from-bridge")
    _barrier(operator)  # the hub has processed the operator's forged puts
    _barrier(bridge)  # ... and anything routed to the bridge is queued ahead of this reply
    state_seen += _drain(hub.state)
    assert state_seen == ["state-from-bridge"]
    # the daemon's local cmd subscriber sees only the daemon's own commands, and the bridge
    # never gets the operator's (it does see its own put: same-session delivery, no network)
    assert set(_drain(hub.cmd)) <= {"cmd-from-daemon"}
    assert "cmd-from-operator" not in _drain(bridge_cmd)


def test_only_bridge_receives_cmd(hub: Hub, cert_dir: Path, sessions: Sessions) -> None:
    operator = sessions.open(_client_config(CLIENT_CFG, cert_dir, hub.endpoint))
    bridge = sessions.open(_client_config(BRIDGE_CFG, cert_dir, hub.endpoint))
    eavesdrop = operator.declare_subscriber(KE_CMD)
    _barrier(operator)  # the hub knows of the eavesdropper's subscription (ACL permitting)
    bridge_cmd = bridge.declare_subscriber(KE_CMD)
    assert "dq" in _wait_for(bridge_cmd, "dq", resend=lambda: hub.session.put(KE_CMD, "dq"))
    _barrier(operator)  # a command routed to the operator would be ahead of this reply
    assert _drain(eavesdrop) == []


def test_status_readable_by_every_role(hub: Hub, cert_dir: Path, sessions: Sessions) -> None:
    for role in ("daemon", "bridge", "operator"):
        client = sessions.open(_role_config(role, cert_dir, hub.endpoint))
        assert _replies(client, KE_STATUS) == ["idle"], role
        events = client.declare_subscriber("wamqp/wam/events")
        seen = _wait_for(
            events, "started", resend=lambda: hub.session.put("wamqp/wam/events", "started")
        )
        assert "started" in seen, role


def _alive(session: zenoh.Session, expect: str) -> set[str]:
    """Liveliness tokens under ``wamqp/wam/alive/`` seen by ``session``, once ``expect`` is."""
    alive: set[str] = set()
    deadline = time.monotonic() + ARRIVE_S
    while expect not in alive and time.monotonic() < deadline:
        time.sleep(0.1)
        replies = session.liveliness().get("wamqp/wam/alive/**", timeout=1.0)
        alive = {str(r.ok.key_expr) for r in replies if r.ok is not None}
    return alive


def test_liveliness_token_only_for_own_role(hub: Hub, cert_dir: Path, sessions: Sessions) -> None:
    bridge = sessions.open(_client_config(BRIDGE_CFG, cert_dir, hub.endpoint))
    operator = sessions.open(_client_config(CLIENT_CFG, cert_dir, hub.endpoint))
    impostor = operator.liveliness().declare_token("wamqp/wam/alive/daemon")
    token = bridge.liveliness().declare_token("wamqp/wam/alive/bridge")
    try:
        assert "wamqp/wam/alive/bridge" in _alive(hub.session, "wamqp/wam/alive/bridge")
        _barrier(operator)  # the hub has processed the impostor's token declaration
        assert _alive(hub.session, "wamqp/wam/alive/bridge") == {"wamqp/wam/alive/bridge"}
        # the daemon's own token does reach the other roles
        daemon_token = hub.session.liveliness().declare_token("wamqp/wam/alive/daemon")
        try:
            assert "wamqp/wam/alive/daemon" in _alive(operator, "wamqp/wam/alive/daemon")
        finally:
            daemon_token.undeclare()
    finally:
        token.undeclare()
        impostor.undeclare()


def test_shipped_files_work_unrendered_from_the_cert_parent_dir(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, sessions: Sessions
) -> None:
    """The documented path: ``wamqp certs --out certs`` then use the files as shipped.

    Zenoh resolves the relative ``certs/…`` paths against the working directory, and the
    daemon loads ``--zenoh-config`` with ``Config.from_file`` and may override endpoints.
    """
    assert certs.main(["--out", str(tmp_path / "certs")]) == 0
    monkeypatch.chdir(tmp_path)
    endpoint = loopback_endpoint("tls")
    daemon_config = zenoh.Config.from_file(DAEMON_CFG)
    daemon_config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    daemon = sessions.open(daemon_config)
    daemon.declare_queryable(KE_GOAL, lambda q: q.reply(KE_GOAL, "accepted"))
    client_config = zenoh.Config.from_file(CLIENT_CFG)
    client_config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    operator = sessions.open(client_config)
    assert _replies(operator, KE_GOAL) == ["accepted"]


def test_ca_bundle_lets_old_and_new_certificates_meet_during_rotation(
    cert_dir: Path, tmp_path: Path, sessions: Sessions
) -> None:
    """docs/security.md, "New CA" step 1: every node trusts both CAs, then swaps certs."""
    new_dir = tmp_path / "new"
    make_certs(new_dir)
    bundle = json.dumps(str(tmp_path / "bundle.pem"))
    (tmp_path / "bundle.pem").write_bytes(
        (cert_dir / "ca.pem").read_bytes() + (new_dir / "ca.pem").read_bytes()
    )
    endpoint = loopback_endpoint("tls")
    daemon_config = zenoh.Config.from_json5(render_zenoh_config(DAEMON_CFG, cert_dir, endpoint))
    daemon_config.insert_json5("transport/link/tls/root_ca_certificate", bundle)
    daemon = sessions.open(daemon_config)  # still on the old certificate
    daemon.declare_queryable(KE_GOAL, lambda q: q.reply(KE_GOAL, "accepted"))
    client_config = _client_config(CLIENT_CFG, new_dir, endpoint)  # already on the new one
    client_config.insert_json5("transport/link/tls/root_ca_certificate", bundle)
    operator = sessions.open(client_config)
    assert _replies(operator, KE_GOAL) == ["accepted"]
    # without the bundle the new-CA client does not trust the old-CA daemon
    with pytest.raises(zenoh.ZError):
        sessions.open(_client_config(CLIENT_CFG, new_dir, endpoint))


def test_the_acl_covers_a_spatial_scene_s_keys_and_v2_payloads(
    hub: Hub, cert_dir: Path, sessions: Sessions
) -> None:
    """The shipped ACL is written for ``wamqp/*/…``: the Baxter scene's ``wamqp/baxter``
    keys carry protocol version 2 messages under the same roles — the bridge's state
    gets through and the operator's forged one does not; the operator's goal gets
    through and the bridge's does not."""
    from wamqp.config import data_dir, load_config
    from wamqp.service import protocol as wire

    cfg = load_config(data_dir() / "spatial" / "baxter_box.toml")
    keys = wire.Keys(cfg.robot.name)
    assert keys.prefix == "wamqp/baxter"
    state = wire.encode(wire.StateMsgV2(version=2, seq=0, stamp_s=0.0,
                                        q=list(cfg.grasp.q_init_rad),
                                        object=[0.55, 0.0, 0.4, 1.0, 0.0, 0.0, 0.0])).decode()
    forged = state.replace('"seq":0', '"seq":1')
    goal = wire.encode(wire.GoalRequestV2(version=2, object=[0.55, 0.0, 0.41, 1, 0, 0, 0])
                       ).decode()
    seen_goals: list[str] = []
    states = hub.session.declare_subscriber(keys.state)
    hub.session.declare_queryable(keys.goal, lambda q: (
        seen_goals.append(q.payload.to_string() if q.payload is not None else ""),
        q.reply(keys.goal, "accepted")))
    operator = sessions.open(_client_config(CLIENT_CFG, cert_dir, hub.endpoint))
    bridge = sessions.open(_client_config(BRIDGE_CFG, cert_dir, hub.endpoint))
    assert _replies(bridge, keys.goal, goal, timeout_s=DENIED_WAIT_S) == []
    operator.put(keys.state, forged)
    got = _wait_for(states, state, resend=lambda: bridge.put(keys.state, state))
    _barrier(operator)  # the hub has processed the operator's forged put
    got += _drain(states)
    assert set(got) == {state}
    assert _replies(operator, keys.goal, goal) == ["accepted"]
    assert seen_goals == [goal]  # the bridge's query never reached the daemon
    assert json.loads(seen_goals[0])["version"] == 2
