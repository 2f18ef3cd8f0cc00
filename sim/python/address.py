"""Network addresses as the command lines give them: 'host:port', '[v6]:port' or a bare port."""
from __future__ import annotations


def parse_address(text: str) -> tuple[str, int]:
    """'host:port' or '[v6]:port' -> (host, port); a bare ':port' or 'port' means 127.0.0.1.
    ValueError saying what is wrong otherwise."""
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")
    if not sep:
        host, port = "", text
    try:
        number = int(port)
    except ValueError:
        raise ValueError(f"address {text!r} is not host:port") from None
    if not 0 < number < 65536:
        raise ValueError(f"port {number} out of range in {text!r}")
    return host or "127.0.0.1", number
