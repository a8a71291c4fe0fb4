"""HMAC-SHA256 signatures on weight manifests: nodes load only what the central learner signed."""

from __future__ import annotations

import hashlib
import hmac
import json

from shared.wire.schemas.manifest import WeightAnnouncement, WeightManifest


class SignatureError(ValueError):
    """A manifest without a signature, or whose signature does not match."""


def _payload(manifest: WeightManifest) -> bytes:
    # Canonical JSON (sorted keys, no whitespace) of every field but the signature itself.
    body = manifest.model_dump(mode="json", exclude={"signature"})
    return json.dumps(body, sort_keys=True, separators=(",", ":")).encode()


def sign(manifest: WeightManifest, key: bytes) -> WeightManifest:
    if not key:
        raise ValueError("an empty HMAC key signs nothing; set TANDEM_MANIFEST_KEY")
    digest = hmac.new(key, _payload(manifest), hashlib.sha256).hexdigest()
    return manifest.model_copy(update={"signature": digest})


def verify(manifest: WeightManifest, key: bytes) -> None:
    """Raise `SignatureError` unless `manifest` carries a valid signature under `key`."""
    if not manifest.signature:
        raise SignatureError(f"manifest {manifest.name} v{manifest.version} is unsigned")
    expected = hmac.new(key, _payload(manifest), hashlib.sha256).hexdigest()
    if not hmac.compare_digest(expected, manifest.signature):
        raise SignatureError(f"manifest {manifest.name} v{manifest.version} has a bad signature")


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _announcement_payload(ann: WeightAnnouncement) -> bytes:
    body = ann.model_dump(mode="json", exclude={"signature", "inline"})
    return json.dumps(body, sort_keys=True, separators=(",", ":")).encode()


def sign_announcement(ann: WeightAnnouncement, key: bytes) -> WeightAnnouncement:
    """Sign an announcement's sequence, reason and chunking together with its (already signed) manifest."""
    if not key:
        raise ValueError("an empty HMAC key signs nothing; set TANDEM_MANIFEST_KEY")
    digest = hmac.new(key, _announcement_payload(ann), hashlib.sha256).hexdigest()
    return ann.model_copy(update={"signature": digest})


def verify_announcement(ann: WeightAnnouncement, key: bytes) -> None:
    """Raise `SignatureError` unless both the announcement and its manifest are validly signed under `key`."""
    verify(ann.manifest, key)
    what = f"announcement #{ann.sequence} of {ann.manifest.name} v{ann.manifest.version}"
    if not ann.signature:
        raise SignatureError(f"{what} is unsigned")
    expected = hmac.new(key, _announcement_payload(ann), hashlib.sha256).hexdigest()
    if not hmac.compare_digest(expected, ann.signature):
        raise SignatureError(f"{what} has a bad signature")
