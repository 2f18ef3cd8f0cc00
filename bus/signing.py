"""Who may publish weights: an Ed25519 key pair. The learner signs every `Weights` it
publishes with the private key; every consumer checks the signature with the public key
before the weights count for anything.

    DIR/weights.key   the private key (PKCS#8 PEM, 0600): `tat learner --signing-key FILE`
    DIR/weights.pub   the public key (PEM): `--weights-key FILE` of the actors and the evaluator

`make_pair(DIR)` writes both once and keeps them afterwards: `tat run` calls it at every
start (in <dir>/keys), `tat keys init DIR` by hand or in a container, and a learner without
--signing-key in its checkpoint folder. `openssl genpkey -algorithm ed25519 -out weights.key`
and `openssl pkey -in weights.key -pubout -out weights.pub` make the same files.

What is signed is `Weights.checksum()` (BLAKE2b-128 over every field, arrays included)
after a fixed prefix: a signature costs one more hash of the arrays, and it holds for that
one message (another version, learner identity or array byte is another checksum). A
signature is 64 bytes, in the message's optional `signature` field.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from cryptography.exceptions import InvalidSignature, UnsupportedAlgorithm
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from tat.bus.lifecycle import write_atomically
from tat.bus.schemas import SIGNATURE_BYTES, Weights

PRIVATE_FILE, PUBLIC_FILE = "weights.key", "weights.pub"
DOMAIN = b"tat/weights/v1\x00"
"""Signed before the checksum, so that these signatures are no signature of anything else."""


class SigningError(ValueError):
    """A key file that is missing, unreadable or not an Ed25519 key of the expected half."""


@dataclass(frozen=True)
class KeyFiles:
    """The two files of one key pair (see the module's docstring)."""

    directory: Path

    @property
    def private(self) -> Path:
        return self.directory / PRIVATE_FILE

    @property
    def public(self) -> Path:
        return self.directory / PUBLIC_FILE


def make_pair(directory: Path) -> KeyFiles:
    """The key pair in `directory`: made now when it has no private key (the folder 0700 if
    new, the private key 0600, the public key 0644), kept otherwise. A missing public key, or
    one that is not the private key's, is written again from the private key."""
    files = KeyFiles(Path(directory))
    files.directory.mkdir(parents=True, exist_ok=True, mode=0o700)
    if not files.private.exists():
        key = Ed25519PrivateKey.generate()
        write_atomically(files.private, key.private_bytes(serialization.Encoding.PEM,
                                                          serialization.PrivateFormat.PKCS8,
                                                          serialization.NoEncryption()), mode=0o600)
    write_public(Signer.load(files.private).public_pem(), files.public)
    return files


def write_public(pem: bytes, path: Path) -> None:
    """`pem` into `path` (0644) unless it holds it already."""
    try:
        if Path(path).read_bytes() == pem:
            return
    except FileNotFoundError:
        pass
    write_atomically(path, pem, mode=0o644)


def _read(path: Path, what: str) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise SigningError(f"cannot read the {what} {path}: {exc.strerror or exc}") from None


class Signer:
    """Signs weights with the learner's private key."""

    def __init__(self, key: Ed25519PrivateKey) -> None:
        self.key = key

    @classmethod
    def load(cls, path: Path) -> Signer:
        """The private key in PEM file `path`, or SigningError saying what is wrong with it."""
        data = _read(path, "signing key")
        try:
            key = serialization.load_pem_private_key(data, password=None)
        except (ValueError, TypeError, UnsupportedAlgorithm) as exc:
            raise SigningError(f"{path} is no unencrypted PEM private key ({exc})") from None
        if not isinstance(key, Ed25519PrivateKey):
            raise SigningError(f"{path} holds no Ed25519 private key but a {type(key).__name__}")
        return cls(key)

    def public_pem(self) -> bytes:
        return self.key.public_key().public_bytes(serialization.Encoding.PEM,
                                                  serialization.PublicFormat.SubjectPublicKeyInfo)

    def sign(self, checksum: str) -> bytes:
        """The 64-byte signature of a Weights checksum."""
        return self.key.sign(DOMAIN + checksum.encode())

    def signed(self, weights: Weights) -> Weights:
        """`weights` with the signature of its checksum."""
        return dataclasses.replace(weights, signature=self.sign(weights.checksum()))


class Verifier:
    """Checks weights against the learner's public key."""

    def __init__(self, key: Ed25519PublicKey, path: Path | None = None) -> None:
        self.key, self.path = key, path

    @classmethod
    def load(cls, path: Path) -> Verifier:
        """The public key in PEM file `path`, or SigningError saying what is wrong with it."""
        data = _read(path, "weights key")
        try:
            key = serialization.load_pem_public_key(data)
        except (ValueError, TypeError, UnsupportedAlgorithm) as exc:
            raise SigningError(f"{path} is no PEM public key ({exc})") from None
        if not isinstance(key, Ed25519PublicKey):
            raise SigningError(f"{path} holds no Ed25519 public key but a {type(key).__name__}")
        return cls(key, Path(path))

    def check(self, checksum: str, signature: bytes | None) -> bool:
        """Whether `signature` is the private key's signature of `checksum`."""
        if signature is None or len(signature) != SIGNATURE_BYTES:
            return False
        try:
            self.key.verify(bytes(signature), DOMAIN + checksum.encode())
        except InvalidSignature:
            return False
        return True

    def verify(self, weights: Weights) -> bool:
        """Whether `weights` carry the learner's signature of exactly these fields."""
        return weights.signature is not None and self.check(weights.checksum(), weights.signature)


def load_verifier(path: Path | None) -> Verifier | None:
    """The Verifier of public key file `path`; None for no path (the weights go unverified)."""
    return None if path is None else Verifier.load(path)
