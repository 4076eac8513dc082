"""Ed25519 signatures of certificates: ``strapcal sign`` and ``strapcal verify REPORT``.

A signed certificate is the certificate's bytes with one block inserted before ``</body>``::

    <!-- strapcal-signature -->
    <section id="signature"> ... <script type="application/json" id="strapcal-signature-data">
    {"payload": {...}, "signature": "<base64>"}</script></section>
    <!-- /strapcal-signature -->

The payload holds the sha256 of the certificate without that block (``content_sha256``), of
each top-level ``<section id=...>`` and of what lies outside every section, the signer, the
time and the public key; the signature is Ed25519 over the payload's canonical JSON. Removing
the block gives back the certificate byte for byte, so a signed certificate stays reproducible
apart from its signature block. Verifying recomputes the digests and names the sections whose
bytes changed after signing.

The private key is a PEM file (``openssl genpkey -algorithm ed25519 -out key.pem``; the public
half: ``openssl pkey -in key.pem -pubout -out pub.pem``). It must live outside the project: it is
read, never copied, and nothing of it but the public key enters the certificate.
"""

from __future__ import annotations

import base64
import datetime as _dt
import hashlib
import html
import json
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from strapcal.errors import InputError

__all__ = [
    "SCHEME",
    "certificate_digests",
    "sign_certificate",
    "split_signature",
    "verify_certificate",
]

SCHEME = "strapcal-ed25519-v1"
_START = "<!-- strapcal-signature -->"
_END = "<!-- /strapcal-signature -->"
_BLOCK = re.compile(re.escape("\n" + _START) + r".*?" + re.escape(_END + "\n"), re.S)
_SECTION = re.compile(r'<section id="([^"]+)"')


def split_signature(text: str) -> tuple[str, str | None]:
    """``(certificate without its signature block, the block or None)``."""
    found = list(_BLOCK.finditer(text))
    if not found:
        if _START in text or _END in text:
            raise InputError("the signature block is damaged (its start or end marker is missing)")
        return text, None
    if len(found) > 1:
        raise InputError("the certificate holds more than one signature block")
    m = found[0]
    return text[: m.start()] + text[m.end() :], m.group(0)


def _sha(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def certificate_digests(content: str) -> dict[str, Any]:
    """sha256 of ``content``, of each top-level ``<section id=...>`` and of the rest."""
    sections: dict[str, str] = {}
    outside = []
    pos = 0
    for m in _SECTION.finditer(content):
        if m.start() < pos:
            continue  # inside the previous section
        end = content.find("</section>", m.start())
        if end < 0:
            break
        end += len("</section>")
        outside.append(content[pos : m.start()])
        name = m.group(1)
        while name in sections:
            name += "'"
        sections[name] = _sha(content[m.start() : end])
        pos = end
    outside.append(content[pos:])
    return {
        "content_sha256": _sha(content),
        "sections": sections,
        "outside_sha256": _sha("".join(outside)),
    }


def _canonical(payload: Mapping[str, Any]) -> bytes:
    return json.dumps(payload, sort_keys=True, separators=(",", ":"), ensure_ascii=True).encode()


def _load_private(pem: bytes, source: str) -> Any:
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
    from cryptography.hazmat.primitives.serialization import load_pem_private_key

    try:
        key = load_pem_private_key(pem, password=None)
    except (ValueError, TypeError) as exc:
        raise InputError(
            f"{source}: not an unencrypted PEM private key ({exc}); make one with "
            "'openssl genpkey -algorithm ed25519 -out key.pem'"
        ) from None
    if not isinstance(key, Ed25519PrivateKey):
        raise InputError(f"{source}: a {type(key).__name__}, not an Ed25519 key")
    return key


def _load_public(pem: bytes, source: str) -> Any:
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey
    from cryptography.hazmat.primitives.serialization import load_pem_public_key

    try:
        key = load_pem_public_key(pem)
    except (ValueError, TypeError) as exc:
        raise InputError(
            f"{source}: not a PEM public key ({exc}); make it with "
            "'openssl pkey -in key.pem -pubout -out pub.pem'"
        ) from None
    if not isinstance(key, Ed25519PublicKey):
        raise InputError(f"{source}: a {type(key).__name__}, not an Ed25519 public key")
    return key


def _raw_public(key: Any) -> str:
    from cryptography.hazmat.primitives.serialization import Encoding, PublicFormat

    raw = key.public_bytes(Encoding.Raw, PublicFormat.Raw)
    return base64.b64encode(raw).decode()


def sign_certificate(
    text: str,
    private_pem: bytes,
    *,
    key_source: str = "key",
    signer: str = "",
    now: _dt.datetime | None = None,
) -> str:
    """``text`` with a signature block (an existing block is replaced)."""
    content, _ = split_signature(text)
    key = _load_private(private_pem, key_source)
    when = (now or _dt.datetime.now(_dt.UTC)).replace(microsecond=0).isoformat()
    payload = {
        "scheme": SCHEME,
        **certificate_digests(content),
        "signer": signer,
        "signed_at": when,
        "public_key": _raw_public(key.public_key()),
    }
    sig = base64.b64encode(key.sign(_canonical(payload))).decode()
    data = json.dumps({"payload": payload, "signature": sig}, sort_keys=True, indent=1)
    data = data.replace("</", "<\\/")  # never closes the script element
    fingerprint = hashlib.sha256(base64.b64decode(payload["public_key"])).hexdigest()[:16]
    who = f" by {html.escape(signer)}" if signer else ""
    block = (
        f"\n{_START}\n"
        '<section id="signature" class="signature"><h2>Signature</h2>\n'
        f"<p>Signed{who} on {when} with Ed25519 key {fingerprint} (sha256 of the public key). "
        "The signature covers the sha256 of this certificate without this block: "
        f"<code>{payload['content_sha256']}</code>. Check it with "
        "<code>strapcal verify THIS.html --pubkey PUB.pem</code>.</p>\n"
        '<script type="application/json" id="strapcal-signature-data">\n'
        f"{data}\n</script>\n</section>\n{_END}\n"
    )
    i = content.rfind("</body>")
    if i < 0:
        return content + block
    return content[:i] + block + content[i:]


def verify_certificate(text: str, public_pem: bytes, *, key_source: str = "pubkey") -> list[str]:
    """The problems of a signed certificate (empty: the signature holds and nothing changed).

    Each problem names what is wrong: no signature, a signature that another key made or that
    does not match its payload, or each section changed, added or removed since signing.
    """
    from cryptography.exceptions import InvalidSignature

    key = _load_public(public_pem, key_source)
    content, block = split_signature(text)
    if block is None:
        return ["the certificate is not signed (no signature block); sign it with 'strapcal sign'"]
    m = re.search(r'<script type="application/json" id="strapcal-signature-data">\n(.*?)\n'
                  r"</script>", block, re.S)  # fmt: skip
    try:
        if m is None:
            raise ValueError("no data")
        data = json.loads(m.group(1).replace("<\\/", "</"))
        payload, sig = data["payload"], base64.b64decode(data["signature"])
    except (ValueError, KeyError, TypeError):
        return ["the signature block is damaged (its data does not parse)"]
    if payload.get("scheme") != SCHEME:
        return [
            f"unknown signature scheme {payload.get('scheme')!r} (this strapcal reads {SCHEME})"
        ]
    try:
        key.verify(sig, _canonical(payload))
    except InvalidSignature:
        mine = _raw_public(key)
        if payload.get("public_key") != mine:
            return [f"signed with another key than {key_source} (or the signature was edited)"]
        return ["the signature does not match its signed data: the signature block was edited"]
    now = certificate_digests(content)
    if now["content_sha256"] == payload["content_sha256"]:
        return []
    problems = []
    old: Mapping[str, str] = payload.get("sections", {})
    new: Mapping[str, str] = now["sections"]
    for name in old:
        if name not in new:
            problems.append(f"section {name!r} was removed after signing")
        elif new[name] != old[name]:
            problems.append(f"section {name!r} changed after signing")
    problems += [f"section {name!r} was added after signing" for name in new if name not in old]
    if now["outside_sha256"] != payload.get("outside_sha256"):
        problems.append("text outside the sections (head, title, styles) changed after signing")
    return problems or ["the certificate changed after signing"]


def project_root_of(path: Path) -> Path | None:
    """The nearest folder above ``path`` holding a pipeline.yaml, or ``None``."""
    for parent in path.resolve().parents:
        if (parent / "pipeline.yaml").is_file():
            return parent
    return None
