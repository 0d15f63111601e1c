"""Zenoh credentials: a fleet's own certificate authority, one certificate per member, and the roster.

A credentials directory (``gcs keys init`` makes one in the user config directory) holds

  ca.pem, ca.key         the fleet's CA (ca.key only where members are issued: keep it on the station)
  <name>.pem, <name>.key one member: its certificate (common name = the member's name) and key
  members.toml           every member's role, and for a fleet the UAV ids it may speak for

Zenoh runs TLS with mutual authentication on these (zenoh manual, "TLS authentication"): a process
without a certificate of this CA cannot open a session with a member at all. Inside, access control
(``utm_protocol.access``) matches the peer's certificate common name to its role in the roster.
Certificates are made with `cryptography` (ECDSA P-256, SHA-256).
"""

from __future__ import annotations

import datetime
import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

from utm_protocol.signing import exposed, private_directory, write_private

ROLES = ("station", "fleet", "router")
DEFAULT_MEMBERS = {"station": "station", "fleet": "fleet", "router": "router"}  # role -> the member a tool uses by default
NAME = re.compile(r"[a-z0-9][a-z0-9-]{0,39}")
VALID_DAYS = 825  # what browsers accept for a leaf certificate; `gcs keys issue --force` renews one


@dataclass(frozen=True)
class Member:
    name: str
    role: str
    vehicles: tuple[int, ...] | None = None  # a fleet's UAV ids; None: any (and only fleets have them)


@dataclass(frozen=True)
class Credentials:
    """One member's view of a credentials directory: what its zenoh session needs."""

    directory: Path
    member: Member
    members: tuple[Member, ...]

    @property
    def ca(self) -> Path:
        return self.directory / "ca.pem"

    @property
    def certificate(self) -> Path:
        return self.directory / f"{self.member.name}.pem"

    @property
    def key(self) -> Path:
        return self.directory / f"{self.member.name}.key"


def default_directory() -> Path:
    import platformdirs

    return Path(platformdirs.user_config_dir("utm-groundstation")) / "zenoh"


# -- reading ---------------------------------------------------------------------------------
def for_tool(directory: str | Path | None, name: str | None, role: str) -> Credentials | None:
    """The credentials a tool's ``--zenoh-tls DIR [--zenoh-member NAME]`` name (None without a DIR); the
    member defaults to the role's own (station, fleet, router) and must hold that role."""
    if directory is None:
        if name is not None:
            raise ValueError("--zenoh-member needs --zenoh-tls DIR")
        return None
    creds = load(directory, name or DEFAULT_MEMBERS[role])
    if creds.member.role != role:
        raise ValueError(f"member {creds.member.name!r} is a {creds.member.role}, not a {role}")
    return creds


def load(directory: str | Path, name: str) -> Credentials:
    """`name`'s credentials in `directory`; ValueError naming what is missing or wrong."""
    directory = Path(directory)
    members = read_roster(directory)
    member = next((m for m in members if m.name == name), None)
    if member is None:
        raise ValueError(f"{directory}: no member {name!r} in members.toml (members: {', '.join(m.name for m in members)}; "
                         f"`gcs keys issue {name} --role ROLE` adds one)")
    creds = Credentials(directory, member, members)
    for path in (creds.ca, creds.certificate, creds.key):
        if not path.is_file():
            raise ValueError(f"{path}: missing (copy it from the station's credentials directory, or `gcs keys issue`)")
    if (why := exposed(creds.key)) is not None:
        raise ValueError(why)
    _check_certificate(creds)
    return creds


def read_roster(directory: Path) -> tuple[Member, ...]:
    path = directory / "members.toml"
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{directory}: not a credentials directory (no members.toml; `gcs keys init` makes one)") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"{path}: cannot read the roster ({exc})") from None
    entries = data.get("members")
    if not isinstance(entries, dict) or not entries:
        raise ValueError(f"{path}: no [members.<name>] tables")
    return tuple(_member(path, name, entry) for name, entry in entries.items())


def _member(path: Path, name: str, entry: object) -> Member:
    if not NAME.fullmatch(name):
        raise ValueError(f"{path}: member name {name!r} must be 1-40 lower-case letters, digits or '-'")
    if not isinstance(entry, dict) or entry.get("role") not in ROLES:
        raise ValueError(f"{path}: members.{name}.role must be one of {', '.join(ROLES)}")
    vehicles = entry.get("vehicles")
    if vehicles is not None:
        if entry["role"] != "fleet":
            raise ValueError(f"{path}: members.{name}.vehicles: only a fleet speaks for vehicles")
        if not isinstance(vehicles, list) or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in vehicles):
            raise ValueError(f"{path}: members.{name}.vehicles must be a list of UAV ids (1 or more)")
        vehicles = tuple(sorted(set(vehicles)))
    return Member(name, entry["role"], vehicles)


def _check_certificate(creds: Credentials) -> None:
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    try:
        cert = x509.load_pem_x509_certificate(creds.certificate.read_bytes())
        ca = x509.load_pem_x509_certificate(creds.ca.read_bytes())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{creds.certificate}: not a PEM certificate ({exc})") from None
    names = [a.value for a in cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)]
    if names != [creds.member.name]:
        raise ValueError(f"{creds.certificate}: issued to {names}, not to member {creds.member.name!r}")
    try:
        cert.verify_directly_issued_by(ca)
    except Exception:
        raise ValueError(f"{creds.certificate}: not issued by {creds.ca}") from None
    now = datetime.datetime.now(datetime.timezone.utc)
    if not cert.not_valid_before_utc <= now <= cert.not_valid_after_utc:
        raise ValueError(f"{creds.certificate}: expired or not yet valid ({cert.not_valid_before_utc:%Y-%m-%d} to "
                         f"{cert.not_valid_after_utc:%Y-%m-%d}; `gcs keys issue {creds.member.name} --force` renews it)")


# -- making ----------------------------------------------------------------------------------
def init(directory: str | Path, force: bool = False) -> tuple[Member, ...]:
    """A new CA in `directory` and the default members (station, fleet for any UAV, router)."""
    directory = Path(directory)
    if (directory / "ca.pem").exists() and not force:
        raise FileExistsError(f"{directory}: zenoh credentials exist already (use --force to replace them)")
    private_directory(directory)
    ca_key = _new_key()
    _write(directory / "ca.key", _key_pem(ca_key), private=True)
    _write(directory / "ca.pem", _cert_pem(_ca_certificate(ca_key)))
    (directory / "members.toml").unlink(missing_ok=True)
    return tuple(issue(directory, name, role, force=True) for role, name in DEFAULT_MEMBERS.items())


def issue(directory: str | Path, name: str, role: str, vehicles: list[int] | None = None, force: bool = False) -> Member:
    """A certificate for member `name`, signed by the directory's CA, and its line in the roster."""
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    directory = Path(directory)
    if not NAME.fullmatch(name):
        raise ValueError(f"member name {name!r} must be 1-40 lower-case letters, digits or '-'")
    if role not in ROLES:
        raise ValueError(f"role {role!r} must be one of {', '.join(ROLES)}")
    if vehicles is not None and role != "fleet":
        raise ValueError("--vehicles: only a fleet speaks for vehicles")
    if vehicles is not None and not all(v >= 1 for v in vehicles):
        raise ValueError("--vehicles: UAV ids are 1 or more")
    try:
        ca_key = serialization.load_pem_private_key((directory / "ca.key").read_bytes(), None)
        ca = x509.load_pem_x509_certificate((directory / "ca.pem").read_bytes())
    except FileNotFoundError as exc:
        raise ValueError(f"{exc.filename}: missing; issue members where `gcs keys init` made the CA") from None
    members = {m.name: m for m in (read_roster(directory) if (directory / "members.toml").exists() else ())}
    if name in members and not force:
        raise FileExistsError(f"{directory}: member {name!r} exists already (use --force to issue it again)")
    member = Member(name, role, tuple(sorted(set(vehicles))) if vehicles is not None else None)
    key = _new_key()
    _write(directory / f"{name}.key", _key_pem(key), private=True)
    _write(directory / f"{name}.pem", _cert_pem(_member_certificate(name, key, ca, ca_key)))
    members[name] = member
    _write(directory / "members.toml", _roster_toml(members.values()))
    return member


def _roster_toml(members) -> str:
    lines = ["# who may speak on the UTM zenoh bus: utm_protocol/access.py turns this into zenoh access control", ""]
    for m in members:
        lines.append(f"[members.{m.name}]")
        lines.append(f'role = "{m.role}"')
        if m.vehicles is not None:
            lines.append(f"vehicles = [{', '.join(map(str, m.vehicles))}]")
        lines.append("")
    return "\n".join(lines)


def _new_key():
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _key_pem(key) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())


def _cert_pem(cert) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return cert.public_bytes(serialization.Encoding.PEM)


def _builder(common_name: str, issuer, public_key, days: int):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    now = datetime.datetime.now(datetime.timezone.utc)
    subject = x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "UTM fleet"), x509.NameAttribute(NameOID.COMMON_NAME, common_name)])
    return (x509.CertificateBuilder().subject_name(subject).issuer_name(issuer or subject).public_key(public_key)
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=days)))


def _ca_certificate(ca_key):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes

    usage = x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True, content_commitment=False,
                          key_encipherment=False, data_encipherment=False, key_agreement=False, encipher_only=False, decipher_only=False)
    return (_builder("utm-fleet-ca", None, ca_key.public_key(), 10 * 365)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(usage, critical=True)
            .sign(ca_key, hashes.SHA256()))


def _member_certificate(name: str, key, ca, ca_key):
    import ipaddress

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID

    # a member both listens and connects; names are checked by the CA's signature and the common
    # name, not by host (zenoh's verify_name_on_connect is off), so one certificate serves any host
    alt_names = x509.SubjectAlternativeName([x509.DNSName(name), x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))])
    return (_builder(name, ca.subject, key.public_key(), VALID_DAYS)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
            .add_extension(alt_names, critical=False)
            .sign(ca_key, hashes.SHA256()))


def _write(path: Path, data: bytes | str, private: bool = False) -> None:
    payload = data.encode() if isinstance(data, str) else data
    if private:
        write_private(path, payload)
        return
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(payload)
