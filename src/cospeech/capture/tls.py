"""A self-signed TLS certificate for serving the capture page on the LAN.

WebXR and the microphone need a secure context: ``http://localhost`` is one
(use it with ``adb reverse``), a LAN address is not, so for LAN use the
server generates a self-signed certificate once and keeps it in
``DIR/.tls/`` (``cert.pem``, ``key.pem``, private key mode 0600).  The
headset's browser warns about it once; compare the SHA-256 fingerprint the
server prints with the one the browser shows before accepting it.

Generated with the ``openssl`` command when present, else with the
``cryptography`` package when installed.
"""

from __future__ import annotations

import datetime
import hashlib
import ipaddress
import os
import shutil
import socket
import ssl
import subprocess
from pathlib import Path

from ..errors import UserError

VALID_DAYS = 825


def _san_entries(host: str) -> list[str]:
    names = {"localhost", socket.gethostname()}
    ips = {"127.0.0.1"}
    try:
        ips.update(socket.gethostbyname_ex(socket.gethostname())[2])
    except OSError:
        pass
    try:
        ipaddress.ip_address(host)
        if host not in ("0.0.0.0", "::"):
            ips.add(host)
    except ValueError:
        names.add(host)
    return [f"DNS:{n}" for n in sorted(names) if n] + [f"IP:{i}" for i in sorted(ips)]


def _with_openssl(cert: Path, key: Path, sans: list[str]) -> None:
    cmd = ["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-sha256",
           "-days", str(VALID_DAYS), "-subj", "/CN=cospeech-capture",
           "-addext", "subjectAltName=" + ",".join(sans),
           "-keyout", str(key), "-out", str(cert)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    if r.returncode != 0:
        raise UserError(f"openssl could not create a certificate: {r.stderr.strip()[:300]}")


def _with_cryptography(cert: Path, key: Path, sans: list[str]) -> None:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import rsa
    from cryptography.x509.oid import NameOID

    k = rsa.generate_private_key(public_exponent=65537, key_size=2048)
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "cospeech-capture")])
    alt = [x509.DNSName(s[4:]) if s.startswith("DNS:") else x509.IPAddress(ipaddress.ip_address(s[3:]))
           for s in sans]
    now = datetime.datetime.now(datetime.timezone.utc)
    c = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(k.public_key())
         .serial_number(x509.random_serial_number()).not_valid_before(now - datetime.timedelta(days=1))
         .not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
         .add_extension(x509.SubjectAlternativeName(alt), critical=False).sign(k, hashes.SHA256()))
    key.write_bytes(k.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                    serialization.NoEncryption()))
    cert.write_bytes(c.public_bytes(serialization.Encoding.PEM))


def ensure_certificate(folder, host: str = "0.0.0.0") -> tuple[Path, Path]:
    """``(cert.pem, key.pem)`` in ``folder/.tls``, generated on first use."""
    d = Path(folder) / ".tls"
    cert, key = d / "cert.pem", d / "key.pem"
    if cert.is_file() and key.is_file():
        return cert, key
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    sans = _san_entries(host)
    tmp_c, tmp_k = d / ".cert.pem.tmp", d / ".key.pem.tmp"
    old = os.umask(0o077)
    try:
        if shutil.which("openssl"):
            _with_openssl(tmp_c, tmp_k, sans)
        else:
            try:
                _with_cryptography(tmp_c, tmp_k, sans)
            except ImportError:
                raise UserError("HTTPS needs a certificate: install openssl or the Python package "
                                "'cryptography', pass --cert/--key, or serve plain HTTP on "
                                "127.0.0.1 with adb reverse") from None
    finally:
        os.umask(old)
    os.replace(tmp_k, key)
    os.replace(tmp_c, cert)
    return cert, key


def fingerprint(cert) -> str:
    """SHA-256 fingerprint of a PEM certificate, as browsers show it (AB:CD:...)."""
    der = ssl.PEM_cert_to_DER_cert(Path(cert).read_text())
    h = hashlib.sha256(der).hexdigest().upper()
    return ":".join(h[i:i + 2] for i in range(0, len(h), 2))


def server_context(cert, key) -> ssl.SSLContext:
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    ctx.minimum_version = ssl.TLSVersion.TLSv1_2
    try:
        ctx.load_cert_chain(str(cert), str(key))
    except (OSError, ssl.SSLError) as e:
        raise UserError(f"cannot load the TLS certificate {cert} / key {key}: {e}") from None
    return ctx
