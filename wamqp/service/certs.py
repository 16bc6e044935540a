"""``wamqp certs``: a throwaway certificate authority and one mTLS identity per role.

What it makes, in ``--out DIR`` (default ``certs``)::

    ca.pem            self-signed CA certificate (the trust root every node loads)
    ca-key.pem        CA private key (0600) - only needed to issue more certificates
    <role>.pem        certificate for each role, signed by the CA, subject CN=<role>
    <role>-key.pem    that role's private key (0600)

Roles default to ``daemon``, ``bridge`` and ``operator``. Why the common name matters: the
secure Zenoh configs in ``config/zenoh/`` turn on mutual TLS, and the daemon's
``access_control`` block grants each permission to a certificate *common name* - so the CN
is the role, and whoever holds ``bridge-key.pem`` may publish robot state, whoever holds
``operator-key.pem`` may send goals, and so on (see ``docs/security.md``). Every role
certificate carries the subject-alternative names ``localhost`` and ``127.0.0.1`` (or the
``--hostname`` values) so TLS hostname verification passes when clients connect to the
daemon's listener by those names, and both the server- and client-auth extended key usages,
because the same identity may listen (the daemon) or connect (everyone else).

``--ca DIR`` issues the roles from the CA already in ``DIR`` instead of making a new one,
e.g. ``wamqp certs --out certs --ca certs --role bridge --force`` replaces only the bridge's
certificate and every other node keeps working.

This is a development/lab CA: the CA key sits next to the certificates unencrypted. For a
real deployment issue the certificates from your own PKI with the same CNs.

``wamqp certs render TEMPLATE --cert-dir DIR`` prints one of the shipped Zenoh configs with
its certificate paths pointed at ``DIR`` (Zenoh resolves relative paths against the process
working directory, so the shipped files only work as-is from the directory holding
``certs/``); :func:`render_zenoh_config` is the same thing as a function.
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import os
import re
import sys
from collections.abc import Sequence
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from wamqp.exceptions import ErrorCode, WamqpError

#: Roles whose certificates ``wamqp certs`` makes by default; the ACL in the daemon config
#: refers to exactly these common names.
DEFAULT_ROLES: tuple[str, ...] = ("daemon", "bridge", "operator")
#: Names the role certificates are valid for; loopback by default.
DEFAULT_HOSTNAMES: tuple[str, ...] = ("localhost", "127.0.0.1")
#: Validity of the CA and the role certificates, in days.
DEFAULT_DAYS = 90
#: Directory the shipped ``config/zenoh/secure-*.json5`` files expect the certificates in,
#: relative to the working directory of the Zenoh process.
DEFAULT_CERT_DIR = "certs"
#: TLS endpoint written in the shipped configs (the daemon listens, the others connect).
DEFAULT_ENDPOINT = "tls/127.0.0.1:7448"

CA_COMMON_NAME = "wamqp throwaway CA"
_ROLE_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
#: Certificates may be issued a little in the past so small clock skews do not reject them.
_BACKDATE = dt.timedelta(minutes=5)


class CertError(WamqpError):
    """Certificates cannot be made or a config cannot be rendered (bad role, files exist…)."""

    code = ErrorCode.INVALID_CONFIG


def _new_key() -> ec.EllipticCurvePrivateKey:
    """A fresh P-256 key: small, fast, and accepted by rustls (Zenoh's TLS stack)."""
    return ec.generate_private_key(ec.SECP256R1())


def _name(common_name: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "wamqp"),
            x509.NameAttribute(NameOID.COMMON_NAME, common_name),
        ]
    )


def _san(hostnames: Sequence[str]) -> x509.SubjectAlternativeName:
    """DNS names stay DNS names; anything that parses as an IP becomes an IP SAN.

    rustls matches an ``x.x.x.x`` server name only against IP SANs, so ``127.0.0.1`` must be
    an ``IPAddress`` entry, not a ``DNSName``.
    """
    entries: list[x509.GeneralName] = []
    for host in hostnames:
        try:
            entries.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            entries.append(x509.DNSName(host))
    return x509.SubjectAlternativeName(entries)


def _write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to a new file readable by the owner only (0600 from the first byte)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)  # O_CREAT's mode does not apply when the file already existed


def _write_public(path: Path, data: bytes) -> None:
    path.write_bytes(data)
    os.chmod(path, 0o644)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _cert_pem(cert: x509.Certificate) -> bytes:
    return cert.public_bytes(serialization.Encoding.PEM)


def _planned_files(out_dir: Path, roles: Sequence[str], new_ca: bool) -> dict[str, Path]:
    files: dict[str, Path] = {}
    if new_ca:
        files = {"ca": out_dir / "ca.pem", "ca-key": out_dir / "ca-key.pem"}
    for role in roles:
        files[role] = out_dir / f"{role}.pem"
        files[f"{role}-key"] = out_dir / f"{role}-key.pem"
    return files


def _key_usage(*, ca: bool) -> x509.KeyUsage:
    return x509.KeyUsage(
        digital_signature=True,
        content_commitment=False,
        key_encipherment=False,
        data_encipherment=False,
        key_agreement=not ca,
        key_cert_sign=ca,
        crl_sign=ca,
        encipher_only=False,
        decipher_only=False,
    )


def _new_ca(
    not_before: dt.datetime, not_after: dt.datetime
) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    key = _new_key()
    name = _name(CA_COMMON_NAME)
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(not_before)
        .not_valid_after(not_after)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(_key_usage(ca=True), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), False)
        .sign(key, hashes.SHA256())
    )
    return cert, key


def _load_ca(ca_dir: Path) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    """Read ``ca.pem`` + ``ca-key.pem`` from a directory made earlier by :func:`make_certs`."""
    cert_path, key_path = ca_dir / "ca.pem", ca_dir / "ca-key.pem"
    try:
        cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
        key = serialization.load_pem_private_key(key_path.read_bytes(), password=None)
    except (OSError, ValueError, TypeError) as exc:
        raise CertError(f"cannot load the CA from {ca_dir}: {exc}", field="ca") from exc
    spki = (serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo)
    if not isinstance(key, ec.EllipticCurvePrivateKey) or (
        key.public_key().public_bytes(*spki) != cert.public_key().public_bytes(*spki)
    ):
        raise CertError(f"{key_path} is not the EC key of {cert_path}", field="ca")
    return cert, key


def _issue_role(
    role: str,
    ca_cert: x509.Certificate,
    ca_key: ec.EllipticCurvePrivateKey,
    san: x509.SubjectAlternativeName,
    not_before: dt.datetime,
    not_after: dt.datetime,
) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    key = _new_key()
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(role))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(not_before)
        .not_valid_after(not_after)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(_key_usage(ca=False), critical=True)
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
            ),
            critical=False,
        )
        .add_extension(san, critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), False
        )
        .sign(ca_key, hashes.SHA256())
    )
    return cert, key


def make_certs(
    out_dir: Path,
    roles: Sequence[str] = DEFAULT_ROLES,
    days: int = DEFAULT_DAYS,
    hostnames: Sequence[str] = DEFAULT_HOSTNAMES,
    *,
    force: bool = False,
    ca_dir: Path | None = None,
) -> dict[str, Path]:
    """Make a throwaway CA and a CA-signed certificate + key per role in ``out_dir``.

    Each role certificate has subject CN = the role name (what the Zenoh ACL matches), SANs
    ``hostnames``, and both server- and client-auth key usages. Private keys are written
    0600. Existing files are never overwritten unless ``force`` is true, so a rerun cannot
    silently invalidate certificates already deployed.

    With ``ca_dir``, no new CA is made: the roles are issued by the CA in
    ``ca_dir/ca.pem`` + ``ca_dir/ca-key.pem`` (to reissue one role without touching the
    others), ``ca.pem`` is copied into ``out_dir`` if that is another directory, and role
    certificates never outlive that CA.

    Returns the paths keyed ``"ca"``, ``"ca-key"`` (the CA key used), ``<role>``,
    ``<role>-key``. Raises :class:`CertError` on bad arguments or existing files.
    """
    roles = list(roles)
    if not roles:
        raise CertError("at least one role is needed", field="roles")
    for role in roles:
        if not _ROLE_RE.match(role) or role in ("ca", "ca-key"):
            raise CertError(
                f"{role!r} is not a usable role name (letters, digits, '_', '.', '-')",
                field="roles",
            )
    if len(set(roles)) != len(roles):
        raise CertError(f"duplicate role in {roles}", field="roles")
    if days < 1:
        raise CertError(f"must be at least 1, got {days}", field="days")
    if not hostnames:
        raise CertError("at least one hostname is needed for the SAN", field="hostnames")

    out_dir = Path(out_dir)
    same_dir = ca_dir is not None and Path(ca_dir).resolve() == out_dir.resolve()
    files = _planned_files(out_dir, roles, new_ca=ca_dir is None)
    if ca_dir is not None and not same_dir:
        files["ca"] = out_dir / "ca.pem"
    existing = sorted(str(p) for p in files.values() if p.exists())
    if existing and not force:
        raise CertError(
            f"refusing to overwrite existing files {existing} (use --force to replace them)",
            field="out",
        )
    if out_dir.exists() and not out_dir.is_dir():
        raise CertError(f"{out_dir} exists and is not a directory", field="out")

    now = dt.datetime.now(dt.UTC)
    not_before, not_after = now - _BACKDATE, now + dt.timedelta(days=days)
    if ca_dir is None:
        ca_cert, ca_key = _new_ca(not_before, not_after)
    else:
        ca_dir = Path(ca_dir)
        ca_cert, ca_key = _load_ca(ca_dir)
        if ca_cert.not_valid_after_utc <= now:
            raise CertError(f"the CA in {ca_dir} has expired", field="ca")
        not_after = min(not_after, ca_cert.not_valid_after_utc)

    out_dir.mkdir(parents=True, exist_ok=True)
    if ca_dir is None:
        _write_private(files["ca-key"], _key_pem(ca_key))
        _write_public(files["ca"], _cert_pem(ca_cert))
    else:
        if not same_dir:
            _write_public(files["ca"], _cert_pem(ca_cert))
        files["ca"] = out_dir / "ca.pem"
        files["ca-key"] = ca_dir / "ca-key.pem"

    san = _san(hostnames)
    for role in roles:
        cert, key = _issue_role(role, ca_cert, ca_key, san, not_before, not_after)
        _write_private(files[f"{role}-key"], _key_pem(key))
        _write_public(files[role], _cert_pem(cert))
    return {name: files[name] for name in ("ca", "ca-key", *_role_keys(roles))}


def _role_keys(roles: Sequence[str]) -> list[str]:
    return [k for role in roles for k in (role, f"{role}-key")]


#: A JSON string literal whose value starts with the default cert dir, e.g. "certs/ca.pem".
_CERT_PATH_RE = re.compile(r'"' + re.escape(DEFAULT_CERT_DIR) + r'/([^"\\]+)"')


def render_zenoh_config(
    template_path: Path,
    cert_dir: Path,
    endpoint: str | None = None,
) -> str:
    """Return the JSON5 text of ``template_path`` with certificate paths under ``cert_dir``.

    The shipped ``config/zenoh/secure-*.json5`` files name their certificates
    ``"certs/<file>"``, which Zenoh resolves against the *process* working directory; this
    rewrites each such string to the absolute ``cert_dir/<file>`` so the config works from
    anywhere, and, if ``endpoint`` is given (e.g. ``"tls/127.0.0.1:17448"``), replaces the
    shipped endpoint ``tls/127.0.0.1:7448`` with it. Feed the result to
    ``zenoh.Config.from_json5``.

    Raises :class:`CertError` if a referenced certificate file does not exist in
    ``cert_dir`` (run ``wamqp certs --out DIR`` first) or the template has no endpoint to
    replace.
    """
    template_path = Path(template_path)
    try:
        text = template_path.read_text(encoding="utf-8")
    except OSError as exc:
        raise CertError(f"cannot read {template_path}: {exc}", field="template") from exc
    cert_dir = Path(cert_dir).resolve()

    missing: list[str] = []

    def _point(match: re.Match[str]) -> str:
        target = cert_dir / match.group(1)
        if not target.is_file():
            missing.append(str(target))
        # json.dumps-style escaping is unnecessary for POSIX paths but keep quotes/backslashes safe
        return '"' + str(target).replace("\\", "\\\\").replace('"', '\\"') + '"'

    text = _CERT_PATH_RE.sub(_point, text)
    if missing:
        raise CertError(
            f"{template_path} refers to missing files {missing}; "
            f"run `wamqp certs --out {cert_dir}` first",
            field="cert_dir",
        )
    if endpoint is not None:
        if DEFAULT_ENDPOINT not in text:
            raise CertError(
                f"{template_path} has no {DEFAULT_ENDPOINT!r} endpoint to replace",
                field="endpoint",
            )
        text = text.replace(DEFAULT_ENDPOINT, endpoint)
    return text


def _parse_make(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="wamqp certs",
        description=(
            "Make a throwaway CA and one certificate per role (CN=<role>) for the secure "
            "Zenoh configs in config/zenoh/. "
            "`wamqp certs render TEMPLATE --cert-dir DIR` prints a config pointed at DIR."
        ),
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=Path(DEFAULT_CERT_DIR),
        help="directory to write into (default: %(default)s)",
    )
    parser.add_argument(
        "--role",
        action="append",
        dest="roles",
        metavar="NAME",
        help="role / common name to issue (repeatable; default: " + ", ".join(DEFAULT_ROLES) + ")",
    )
    parser.add_argument(
        "--hostname",
        action="append",
        dest="hostnames",
        metavar="NAME",
        help="DNS name or IP for the SAN (repeatable; default: "
        + ", ".join(DEFAULT_HOSTNAMES)
        + ")",
    )
    parser.add_argument(
        "--days", type=int, default=DEFAULT_DAYS, help="validity in days (default: %(default)s)"
    )
    parser.add_argument(
        "--force", action="store_true", help="overwrite existing certificate/key files"
    )
    parser.add_argument(
        "--ca",
        type=Path,
        default=None,
        metavar="DIR",
        help="issue from the existing CA in DIR (ca.pem, ca-key.pem) instead of a new one",
    )
    return parser.parse_args(argv)


def _parse_render(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="wamqp certs render",
        description="Print a Zenoh JSON5 config with its certificate paths under --cert-dir.",
    )
    parser.add_argument("template", type=Path, help="e.g. config/zenoh/secure-daemon.json5")
    parser.add_argument(
        "--cert-dir",
        type=Path,
        default=Path(DEFAULT_CERT_DIR),
        help="directory made by `wamqp certs --out` (default: %(default)s)",
    )
    parser.add_argument(
        "--endpoint", default=None, help=f"replace {DEFAULT_ENDPOINT} with this endpoint"
    )
    parser.add_argument(
        "-o", "--output", type=Path, default=None, help="write here instead of stdout"
    )
    return parser.parse_args(argv)


def main(argv: list[str]) -> int:
    """CLI entry point: ``wamqp certs [--out DIR] ...`` or ``wamqp certs render ...``."""
    try:
        if argv and argv[0] == "render":
            args = _parse_render(argv[1:])
            text = render_zenoh_config(args.template, args.cert_dir, args.endpoint)
            if args.output is None:
                sys.stdout.write(text)
            else:
                args.output.write_text(text, encoding="utf-8")
                print(f"wrote {args.output}")
            return 0
        args = _parse_make(argv)
        files = make_certs(
            args.out,
            roles=tuple(args.roles or DEFAULT_ROLES),
            days=args.days,
            hostnames=tuple(args.hostnames or DEFAULT_HOSTNAMES),
            force=args.force,
            ca_dir=args.ca,
        )
    except CertError as exc:
        print(f"wamqp certs: {exc}", file=sys.stderr)
        return 1
    for path in files.values():
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
