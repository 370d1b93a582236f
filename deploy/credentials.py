"""The compose stack's credentials, made once by its `credentials` service (idempotent).

    python deploy/credentials.py --num-evs N --ca-dir D --ca-key-dir D --grid-dir D --superlink-dir D
                                 --keys-dir D --evs-dir D [--insecure]

What it writes, each into the volume of the only services that need it:
* `ca-dir`: `ca.pem`, the stack's certificate authority (public: every service checks peers with it);
  `ca-key-dir`: `ca.key`, its private key (this service's own volume, kept so a re-run signs again);
* `superlink-dir`: `superlink.pem`/`superlink.key`, the SuperLink's TLS certificate and key;
* `grid-dir`: `grid.secret` (the per-EV tokens' HMAC secret) and `grid.pem`/`grid.key`, its TLS pair;
* `evs-dir/ev-K` (EV K's volume, mounted in supernode-K only): `grid-token` (HMAC-SHA256(secret,
  "ev-K"), grid.membership.ev_token) and `node.key`, the SuperNode's authentication key (EC P-384,
  OpenSSH format, as Flower's `--auth-supernode-private-key` reads it);
* `keys-dir`: `ev-K.pub`, each SuperNode's public key, which the `register` service registers with
  the SuperLink (`flwr supernode register`); the SuperLink admits no other node.

Server certificates name the service (`superlink`, `grid`), `localhost` and 127.0.0.1. With
`--insecure` only the grid's secret and tokens are made. Existing files are kept, so a re-run
(`docker compose up` again) keeps every credential valid; `docker compose down -v` makes new ones. A file
this script would have to replace (half of a key pair, a token or public key that does not match the secret
or private key beside it) is refused with exit code 2 and left as it is.
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import secrets
import sys
from collections.abc import Callable
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # a script of the repository: the project's modules from its root

from common.files import atomic_write  # noqa: E402

VALID_DAYS = 825  # the longest validity TLS clients accept for a server certificate
NODE_CURVE = ec.SECP384R1()  # Flower's SuperNode authentication takes NIST curves


class RefusedError(Exception):
    """An existing credential this script did not make the way it would: kept, and named."""


def _pair(first: Path, second: Path) -> bool:
    """Whether a key pair is there; one half alone is refused (a new pair would replace it)."""
    if first.exists() != second.exists():
        have, lack = (first, second) if first.exists() else (second, first)
        raise RefusedError(f"{have} exists without {lack}: kept; remove it (or the volume) to make a new pair")
    return first.exists()


def _keep_or_write(path: Path, data: bytes, write: Callable[[Path, bytes], None], why: str) -> None:
    """Write `data` where `path` is missing; an existing file must hold it already."""
    if not path.exists():
        write(path, data)
    elif path.read_bytes() != data:
        raise RefusedError(f"{path} exists and is not {why}: kept; remove it (or the volume) to make it again")


def write_private(path: Path, data: bytes) -> None:
    """Write a secret readable by its owner only, atomically (a killed run leaves no half file)."""
    atomic_write(path, data, mode=0o600)


def write_public(path: Path, data: bytes) -> None:
    atomic_write(path, data, mode=0o644)


def _pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def certificate_authority(ca_dir: Path, key_dir: Path) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    """The stack's CA: made once, then read back."""
    key_file, cert_file = key_dir / "ca.key", ca_dir / "ca.pem"
    if _pair(key_file, cert_file):
        key = serialization.load_pem_private_key(key_file.read_bytes(), None)
        assert isinstance(key, ec.EllipticCurvePrivateKey)
        return key, x509.load_pem_x509_certificate(cert_file.read_bytes())
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "fedv2g compose CA")])
    now = dt.datetime.now(dt.UTC)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number()).not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=VALID_DAYS))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
            .sign(key, hashes.SHA256()))
    write_private(key_file, _pem_key(key))
    write_public(cert_file, cert.public_bytes(serialization.Encoding.PEM))
    return key, cert


def server_certificate(ca: tuple[ec.EllipticCurvePrivateKey, x509.Certificate], folder: Path, name: str) -> None:
    """`name`.pem / `name`.key in `folder`: a TLS server certificate for the service `name`, localhost
    and 127.0.0.1 (the stack on the host's network), signed by the CA. Kept when present."""
    cert_file, key_file = folder / f"{name}.pem", folder / f"{name}.key"
    if _pair(cert_file, key_file):
        return
    ca_key, ca_cert = ca
    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.UTC)
    alt = x509.SubjectAlternativeName([x509.DNSName(name), x509.DNSName("localhost"),
                                       x509.IPAddress(ipaddress.ip_address("127.0.0.1"))])
    cert = (x509.CertificateBuilder().subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
            .issuer_name(ca_cert.subject).public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=VALID_DAYS))
            .add_extension(alt, critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([x509.oid.ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
            .sign(ca_key, hashes.SHA256()))
    write_private(key_file, _pem_key(key))
    write_public(cert_file, cert.public_bytes(serialization.Encoding.PEM))


def node_key(ev_dir: Path, keys_dir: Path, k: int) -> None:
    """EV k's SuperNode key pair: the private key in its own volume, the public key for registration."""
    private, public = ev_dir / "node.key", keys_dir / f"ev-{k}.pub"
    if private.exists():
        key = serialization.load_ssh_private_key(private.read_bytes(), None)
        assert isinstance(key, ec.EllipticCurvePrivateKey)
    else:
        key = ec.generate_private_key(NODE_CURVE)
        write_private(private, key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.OpenSSH,
                                                 serialization.NoEncryption()))
    _keep_or_write(public, key.public_key().public_bytes(serialization.Encoding.OpenSSH,
                                                         serialization.PublicFormat.OpenSSH) + b"\n",
                   write_public, f"the public key of {private}")


def grid_tokens(grid_dir: Path, evs_dir: Path, n: int) -> None:
    """The grid's secret (made once) and each EV's token in that EV's folder."""
    from grid.bootstrap import read_secret
    from grid.membership import ev_token

    secret_file = grid_dir / "grid.secret"
    if not secret_file.exists():
        write_private(secret_file, secrets.token_hex(32).encode() + b"\n")
        print(f"credentials: new grid secret in {secret_file}")
    secret = read_secret(secret_file)
    assert secret is not None
    for k in range(n):
        _keep_or_write(evs_dir / f"ev-{k}" / "grid-token", ev_token(secret, f"ev-{k}").encode() + b"\n",
                       write_private, f"ev-{k}'s token of {secret_file}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--num-evs", "--evs", dest="evs", type=int, required=True)
    for name in ("ca", "ca-key", "grid", "superlink", "keys", "evs"):
        parser.add_argument(f"--{name}-dir", type=Path, required=True)
    parser.add_argument("--insecure", action="store_true", help="the grid's secret and tokens only: no TLS, no "
                        "SuperNode keys")
    args = parser.parse_args(argv)
    missing = [d for d in (args.grid_dir, *(args.evs_dir / f"ev-{k}" for k in range(args.evs))) if not d.is_dir()]
    if not args.insecure:
        missing += [d for d in (args.ca_dir, args.ca_key_dir, args.superlink_dir, args.keys_dir) if not d.is_dir()]
    if missing:
        print(f"credentials: {', '.join(map(str, missing))}: missing (mount each volume there)", file=sys.stderr)
        return 2
    try:
        grid_tokens(args.grid_dir, args.evs_dir, args.evs)
        if args.insecure:
            print(f"credentials: grid tokens of {args.evs} EVs; no TLS and no SuperNode authentication (--insecure)")
            return 0
        ca = certificate_authority(args.ca_dir, args.ca_key_dir)
        server_certificate(ca, args.superlink_dir, "superlink")
        server_certificate(ca, args.grid_dir, "grid")
        for k in range(args.evs):
            node_key(args.evs_dir / f"ev-{k}", args.keys_dir, k)
    except RefusedError as exc:
        print(f"credentials: error: {exc}", file=sys.stderr)
        return 2
    print(f"credentials: CA, TLS certificates of the SuperLink and the grid, grid tokens and SuperNode keys of "
          f"{args.evs} EVs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
