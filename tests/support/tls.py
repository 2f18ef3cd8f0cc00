"""Certificates checked with the openssl command, as a client would check the router's."""
from __future__ import annotations

import subprocess
from pathlib import Path


def verified_names(ca: bytes, certificate: bytes, folder: Path) -> str:
    """`certificate` verified against `ca` (CalledProcessError if it does not verify); its
    subjectAltName extension as openssl prints it ("DNS:router, IP Address:127.0.0.1")."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "ca.pem").write_bytes(ca)
    (folder / "router.pem").write_bytes(certificate)
    subprocess.run(["openssl", "verify", "-CAfile", str(folder / "ca.pem"), str(folder / "router.pem")], check=True,
                   capture_output=True)
    return subprocess.run(["openssl", "x509", "-noout", "-ext", "subjectAltName", "-in", str(folder / "router.pem")],
                          check=True, capture_output=True, text=True).stdout
