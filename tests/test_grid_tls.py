"""TLS and mTLS to the grid service: an EV link with the node config's certificates gets through,
one without them does not. Certificates are made here (cryptography, a dependency of flwr)."""

from __future__ import annotations

import datetime as dt
import ipaddress
import re
import subprocess
import sys

import grpc
import numpy as np
import pytest
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID
from service_helpers import grid_service

from client.client_app import grid_tls
from client.envs.remote_grid import GridServiceError, RemoteGridLink
from common.proto import grid_pb2 as pb
from common.proto import grid_pb2_grpc as pb_grpc
from grid.membership import ev_token

SECRET = b"0123456789abcdef-tls-test-secret"


def _pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _cert(subject: str, key, issuer: x509.Name | None = None, issuer_key=None, *, ca: bool = False,
          san: x509.SubjectAlternativeName | None = None) -> x509.Certificate:
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject)])
    now = dt.datetime.now(dt.UTC)
    builder = (x509.CertificateBuilder().subject_name(name).issuer_name(issuer or name)
               .public_key(key.public_key()).serial_number(x509.random_serial_number())
               .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=1))
               .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True))
    if san is not None:
        builder = builder.add_extension(san, critical=False)
    return builder.sign(issuer_key or key, hashes.SHA256())


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    """A CA, the grid's certificate for 127.0.0.1 and one EV's client certificate, as PEM files."""
    d = tmp_path_factory.mktemp("pki")
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = _cert("fedv2g test CA", ca_key, ca=True)
    files = {}
    for name, san in [("grid", x509.SubjectAlternativeName([x509.IPAddress(ipaddress.ip_address("127.0.0.1")),
                                                            x509.DNSName("localhost")])), ("ev-0", None)]:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = _cert(name, key, ca.subject, ca_key, san=san)
        files[f"{name}.key"] = _pem_key(key)
        files[f"{name}.pem"] = cert.public_bytes(serialization.Encoding.PEM)
    files["ca.pem"] = ca.public_bytes(serialization.Encoding.PEM)
    for name, data in files.items():
        (d / name).write_bytes(data)
    return d


def _serve(tmp_path, pki, *extra: str, client: bool = False):
    creds = grpc.ssl_channel_credentials(
        (pki / "ca.pem").read_bytes(),
        (pki / "ev-0.key").read_bytes() if client else None, (pki / "ev-0.pem").read_bytes() if client else None)
    return grid_service(tmp_path, "--num-evs", "1", "--wire", "batch", "--tls-cert", str(pki / "grid.pem"), "--tls-key",
                        str(pki / "grid.key"), *extra, secret=SECRET, credentials=creds)


def _episode(target: str, root: bytes | None, client_cert: tuple[bytes, bytes] | None, timeout_s: float = 20):
    """Join as ev-0 and play one episode as one batch; returns its 24 broadcasts."""
    with RemoteGridLink(target, "ev-0", [2, 40], ev_token(SECRET, "ev-0"), root_certificates=root,
                        client_cert=client_cert, timeout_s=timeout_s) as link:
        link.begin_episode(0, 24)
        return link.exchange_episode(0, np.full(24, 2), np.full(24, 0.01))


def test_tls_with_the_node_configs_root_certificate(tmp_path, pki):
    root, client_cert = grid_tls({"grid-root-cert": str(pki / "ca.pem")})
    assert client_cert is None
    with _serve(tmp_path, pki) as (target, proc):
        replies = _episode(target, root, None)
        assert len(replies) == 24 and all(np.isfinite(r.g_mw) for r in replies)
        with pytest.raises(GridServiceError, match="did not answer"):  # plaintext does not reach a TLS grid
            _episode(target, None, None, timeout_s=3)
        assert proc.poll() is None


def test_mtls_needs_the_evs_certificate(tmp_path, pki):
    root, client_cert = grid_tls({"grid-root-cert": str(pki / "ca.pem"), "grid-client-cert": str(pki / "ev-0.pem"),
                                  "grid-client-key": str(pki / "ev-0.key")})
    assert client_cert is not None
    with _serve(tmp_path, pki, "--tls-client-ca", str(pki / "ca.pem"), client=True) as (target, proc):
        assert len(_episode(target, root, client_cert)) == 24
        with pytest.raises(GridServiceError, match="did not answer"):  # an mTLS grid needs a client certificate
            _episode(target, root, None, timeout_s=3)
        # ev-0's certificate, ev-1's own token: the certificate names the EV, so it cannot act for ev-1
        with pytest.raises(GridServiceError, match=r"PERMISSION_DENIED: the client certificate names \['ev-0'\]"):
            RemoteGridLink(target, "ev-1", [4, 40], ev_token(SECRET, "ev-1"), root_certificates=root,
                           client_cert=client_cert, timeout_s=20)
        # the same on every call that names an EV, not only Join
        creds = grpc.ssl_channel_credentials(root, client_cert[0], client_cert[1])
        with grpc.secure_channel(target, creds) as channel:
            stub = pb_grpc.GridStub(channel)
            sub = pb.Submission(ev_id="ev-1", token=ev_token(SECRET, "ev-1"), episode=1,
                                actions=[pb.SlotAction(slot=0, bus_id=4, power_mw=0.0)])
            calls = [lambda: stub.Submit(sub, timeout=10), lambda: list(stub.Session(iter([sub]), timeout=10)),
                     lambda: list(stub.Subscribe(pb.SubscribeRequest(ev_id="ev-1", token=ev_token(SECRET, "ev-1")),
                                                 timeout=10))]
            for call in calls:
                with pytest.raises(grpc.RpcError) as err:
                    call()
                assert err.value.code() == grpc.StatusCode.PERMISSION_DENIED
                assert "the client certificate names ['ev-0'], not EV 'ev-1'" in err.value.details()
        assert proc.poll() is None


def test_mtls_without_a_server_certificate_is_refused(tmp_path, pki):
    res = subprocess.run([sys.executable, "-m", "fedv2g", "grid", "serve", "--port", "1", "--insecure",
                          "--tls-client-ca", str(pki / "ca.pem")], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "--tls-client-ca (mTLS) needs --tls-cert and --tls-key" in res.stderr, res.stderr


@pytest.mark.parametrize(("node_config", "text"), [
    ({"grid-root-cert": "/nonexistent/ca.pem"}, "grid-root-cert='/nonexistent/ca.pem': cannot read it"),
    ({"grid-root-cert": "{ca}", "grid-client-cert": "{cert}"}, "grid-client-cert and grid-client-key go together"),
    ({"grid-client-cert": "{cert}", "grid-client-key": "{key}"}, "grid-client-cert needs grid-root-cert"),
])
def test_bad_tls_node_config_is_a_clear_error(pki, node_config, text):
    paths = {"ca": pki / "ca.pem", "cert": pki / "ev-0.pem", "key": pki / "ev-0.key"}
    with pytest.raises(ValueError, match=re.escape(text)):
        grid_tls({k: v.format(**paths) for k, v in node_config.items()})


def test_no_tls_keys_means_plaintext():
    assert grid_tls({"grid-address": "x:1"}) == (None, None)
