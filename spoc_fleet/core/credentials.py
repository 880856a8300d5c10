"""A fleet's credentials: a CA, X.509 certificates and keys, and Zenoh passwords, made with `cryptography`.

`spoc-fleet fleet init` writes them; `spoc-export bundle` copies one copter's; `spoc-export verify` and
`fleet check` check them with `check_certificate`. Keys are EC P-256 (rustls, which zenoh's TLS link uses,
accepts them), certificates are X.509 v3 signed by the fleet's own CA; the common name of a participant's
certificate is its Zenoh user name, so the router's ACL can bind a user to its certificate. Every secret
(private key, password, the router's user dictionary) is written with mode 0600.
"""

from __future__ import annotations

import datetime as _dt
import ipaddress
import os
import secrets
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from spoc_fleet.core.errors import SpocInputError
from spoc_fleet.core.fleet import FLEET_SCHEMA

SECRET_MODE = 0o600
DEFAULT_DAYS = 825  # the longest validity browsers accept for a leaf; a fleet re-runs `fleet init` before


def new_key() -> ec.EllipticCurvePrivateKey:
    return ec.generate_private_key(ec.SECP256R1())


def new_password() -> str:
    """A random password for Zenoh user/password authentication (256 bits, URL-safe, no ':' or newline)."""
    return secrets.token_urlsafe(32)


def _name(common_name: str, fleet: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, f"spoc fleet {fleet}"),
                      x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _now() -> _dt.datetime:
    return _dt.datetime.now(_dt.timezone.utc)


def make_ca(fleet: str, days: int = DEFAULT_DAYS, not_before: _dt.datetime | None = None):
    """A self-signed CA certificate for the fleet; returns (key, certificate)."""
    key = new_key()
    start = not_before or _now() - _dt.timedelta(minutes=5)
    name = _name(f"{fleet} fleet CA", fleet)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number()).not_valid_before(start)
            .not_valid_after(start + _dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    return key, cert


def make_leaf(ca_key, ca_cert: x509.Certificate, common_name: str, fleet: str, hosts: list[str] = (),
              days: int = DEFAULT_DAYS, not_before: _dt.datetime | None = None):
    """A certificate signed by the fleet CA for a participant (client and server use); returns (key, cert).

    `hosts` (IP addresses or DNS names) go into the subject alternative names: a client checks the
    router's certificate against the host it connects to (zenoh `verify_name_on_connect`).
    """
    key = new_key()
    start = not_before or _now() - _dt.timedelta(minutes=5)
    sans: list[x509.GeneralName] = []
    for h in hosts:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            sans.append(x509.DNSName(h))
    if not sans:
        sans.append(x509.DNSName(common_name))
    b = (x509.CertificateBuilder().subject_name(_name(common_name, fleet)).issuer_name(ca_cert.subject)
         .public_key(key.public_key()).serial_number(x509.random_serial_number()).not_valid_before(start)
         .not_valid_after(start + _dt.timedelta(days=days))
         .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
         .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=False, crl_sign=False,
                                      content_commitment=False, key_encipherment=False, data_encipherment=False,
                                      key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
         .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                        critical=False)
         .add_extension(x509.SubjectAlternativeName(sans), critical=False)
         .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False))
    return key, b.sign(ca_key, hashes.SHA256())


def write_secret(path: Path, data: bytes) -> None:
    """Create `path` with mode 0600 from the start (never readable by others, not even for a moment)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, SECRET_MODE)
    try:
        os.write(fd, data)
    finally:
        os.close(fd)
    os.chmod(path, SECRET_MODE)


def key_pem(key) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def cert_pem(cert: x509.Certificate) -> bytes:
    return cert.public_bytes(serialization.Encoding.PEM)


def write_key_pair(key, cert, cert_path: Path, key_path: Path) -> None:
    cert_path.write_bytes(cert_pem(cert))
    write_secret(key_path, key_pem(key))


# ---- checking --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CertInfo:
    common_name: str
    not_after: _dt.datetime


def _load_cert(path: Path, field: str) -> x509.Certificate:
    try:
        return x509.load_pem_x509_certificate(Path(path).read_bytes())
    except FileNotFoundError:
        raise SpocInputError(field, f"{path} does not exist") from None
    except ValueError:
        raise SpocInputError(field, f"{path} is not a PEM certificate") from None


def check_certificate(cert_path: Path, ca_path: Path, key_path: Path | None = None, common_name: str | None = None,
                      field: str = "certificate") -> CertInfo:
    """Raise SpocInputError unless `cert_path` is signed by the CA in `ca_path`, valid now, (with `key_path`)
    matches its private key and (with `common_name`) names that participant."""
    ca = _load_cert(ca_path, "root_ca_certificate")
    cert = _load_cert(cert_path, field)
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        raise SpocInputError(field, f"{cert_path} is not signed by the fleet's CA {ca_path}") from None
    now = _now()
    if not cert.not_valid_before_utc <= now <= cert.not_valid_after_utc:
        raise SpocInputError(field, f"{cert_path} is not valid now (valid {cert.not_valid_before_utc:%Y-%m-%d} to "
                                    f"{cert.not_valid_after_utc:%Y-%m-%d})")
    cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    cn = cn[0].value if cn else ""
    if common_name is not None and cn != common_name:
        raise SpocInputError(field, f"{cert_path} is {cn!r}'s certificate, not {common_name!r}'s")
    if key_path is not None:
        try:
            key = serialization.load_pem_private_key(Path(key_path).read_bytes(), password=None)
        except FileNotFoundError:
            raise SpocInputError(field, f"private key {key_path} does not exist") from None
        except (ValueError, TypeError):
            raise SpocInputError(field, f"{key_path} is not an unencrypted PEM private key") from None
        if key.public_key().public_numbers() != cert.public_key().public_numbers():
            raise SpocInputError(field, f"private key {key_path} does not belong to {cert_path}")
        mode = Path(key_path).stat().st_mode & 0o777
        if mode & 0o077:
            raise SpocInputError(field, f"private key {key_path} is readable by others (mode {mode:o}; chmod 600)")
    return CertInfo(cn, cert.not_valid_after_utc)


# ---- a new fleet ------------------------------------------------------------------------------------------------
def _hosts_for(router_hosts: list[str]) -> list[str]:
    # the ground station's own processes (coordinator, rehearsal) reach the router on loopback
    return list(dict.fromkeys([*router_hosts, "127.0.0.1", "localhost"]))


def formation_homes(n: int) -> list[list[float]]:
    """Where `fleet init` stands n copters (north/east m, to the cm): the thesis mission's take-off formation, the
    first copter at the fleet frame's origin, so their poses never start inside each other's collision distance."""
    from spoc_fleet.core.episode import formation
    from spoc_fleet.core.mission import load_mission

    return [[round(float(v), 2) + 0.0 for v in p[:2]] for p in formation(n, load_mission())]


def init_fleet(out_dir: Path, name: str, copter_ids: list[int], router_hosts: list[str], port: int = 7447,
               connection: str = "serial:///dev/ttyAMA0:921600", days: int = DEFAULT_DAYS) -> Path:
    """Write a secure fleet folder: fleet.toml (TLS, auth, ACL on), the CA, the router's, the coordinator's and
    each copter's certificate, key and password, and the router's user dictionary. Returns the fleet file.

    Built in a temporary folder beside `out_dir` and renamed into place (whole or not at all)."""
    import shutil
    import tempfile

    from spoc_fleet.core.fileio import dumps_toml
    from spoc_fleet.core.fleet import parse_fleet

    from spoc_fleet.core.fileio import check_empty_folder

    out_dir = check_empty_folder(out_dir)
    parent = out_dir.parent if str(out_dir.parent) else Path(".")
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=parent))
    try:
        for sub in ("ca", "router", "coordinator", "copters"):
            (tmp / sub).mkdir(mode=0o700)
        ca_key, ca = make_ca(name, days)
        write_key_pair(ca_key, ca, tmp / "ca" / "ca.pem", tmp / "ca" / "ca.key")
        k, c = make_leaf(ca_key, ca, "router", name, _hosts_for(router_hosts), days)
        write_key_pair(k, c, tmp / "router" / "router.pem", tmp / "router" / "router.key")
        users = {"coordinator": new_password()}
        k, c = make_leaf(ca_key, ca, "coordinator", name, [], days)
        write_key_pair(k, c, tmp / "coordinator" / "coordinator.pem", tmp / "coordinator" / "coordinator.key")
        write_secret(tmp / "coordinator" / "zenoh.password", (users["coordinator"] + "\n").encode())
        for cid in copter_ids:
            d = tmp / "copters" / str(cid)
            d.mkdir(mode=0o700)
            user = f"copter-{cid}"
            users[user] = new_password()
            k, c = make_leaf(ca_key, ca, user, name, [], days)
            write_key_pair(k, c, d / "copter.pem", d / "copter.key")
            write_secret(d / "zenoh.password", (users[user] + "\n").encode())
        write_secret(tmp / "router" / "users.txt", "".join(f"{u}:{p}\n" for u, p in users.items()).encode())
        host = router_hosts[0]
        data = {
            "schema": FLEET_SCHEMA, "name": name,
            "description": f"{len(copter_ids)} copters, made by spoc-fleet fleet init (TLS, auth and ACL on)",
            "zenoh": {"mode": "client", "connect": [f"tls/{host}:{port}"], "listen": [], "multicast_scouting": False,
                      "tls": {"root_ca_certificate": "ca/ca.pem", "connect_certificate": "copters/{id}/copter.pem",
                              "connect_private_key": "copters/{id}/copter.key", "enable_mtls": True},
                      "auth": {"user": "copter-{id}", "password_file": "copters/{id}/zenoh.password"}},
            "coordinator": {"user": "coordinator", "password_file": "coordinator/zenoh.password",
                            "certificate": "coordinator/coordinator.pem", "private_key": "coordinator/coordinator.key"},
            "router": {"listen": [f"tls/0.0.0.0:{port}"], "certificate": "router/router.pem",
                       "private_key": "router/router.key", "users_file": "router/users.txt"},
            "acl": {"enabled": True},
            "copter": [{"id": cid, "connection": connection, "home_ne_m": home}
                       for cid, home in zip(copter_ids, formation_homes(len(copter_ids)))],
        }
        parse_fleet(data, "fleet init")  # what we write must load
        header = (f"# Fleet {name!r} ({FLEET_SCHEMA}), written by `spoc-fleet fleet init`. Paths are relative to this file;\n"
                  "# {id} is the copter's id. ca/ca.key signs new certificates: keep it off the copters (offline).\n"
                  "# home_ne_m: where each copter stands before take-off (north/east m of the fleet's frame; the thesis\n"
                  "# formation here): set each to its real place, the poses and the collision rule use it.\n"
                  "# Every key and password is mode 0600. `spoc-export bundle --fleet` gives each copter only its own.\n")
        (tmp / "fleet.toml").write_text(header + dumps_toml(data), encoding="utf-8")
        if out_dir.exists():
            out_dir.rmdir()
        os.replace(tmp, out_dir)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return out_dir / "fleet.toml"
