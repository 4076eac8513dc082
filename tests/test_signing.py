"""Signed certificates: strapcal sign and strapcal verify REPORT --pubkey, on a real certificate
of the example project, with real Ed25519 keys (the cryptography library), through the CLI."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from cryptography.hazmat.primitives.serialization import (
    Encoding,
    NoEncryption,
    PrivateFormat,
    PublicFormat,
)

from engine_plugins.projects import cli
from strapcal.report.signing import certificate_digests, split_signature


def _keypair(folder: Path, name: str) -> tuple[Path, Path]:
    folder.mkdir(parents=True, exist_ok=True)
    key = Ed25519PrivateKey.generate()
    priv, pub = folder / f"{name}.pem", folder / f"{name}.pub.pem"
    priv.write_bytes(key.private_bytes(Encoding.PEM, PrivateFormat.PKCS8, NoEncryption()))
    pub.write_bytes(key.public_key().public_bytes(Encoding.PEM, PublicFormat.SubjectPublicKeyInfo))
    return priv, pub


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("sign") / "demo"
    assert cli(None, "init", "--example", str(root)).returncode == 0
    run = cli(root, "run", "-q")
    assert run.returncode == 0, run.stderr
    return root


def test_a_signed_certificate_verifies_and_is_the_certificate_plus_one_block(
    demo: Path, tmp_path: Path
) -> None:
    priv, pub = _keypair(tmp_path / "keys", "lab")
    report = demo / "reports" / "sim-0001.html"
    original = report.read_text()
    proc = cli(None, "sign", str(report), "--key", str(priv), "--signer", "QA, J. Doe")
    assert proc.returncode == 0, proc.stderr
    signed = demo / "reports" / "sim-0001.signed.html"
    text = signed.read_text()
    content, block = split_signature(text)
    assert content == original and block is not None  # byte for byte, apart from the block
    assert "QA, J. Doe" in block and certificate_digests(original)["content_sha256"] in block
    assert report.read_text() == original  # the pipeline's copy is untouched
    ok = cli(None, "verify", str(signed), "--pubkey", str(pub))
    assert ok.returncode == 0 and "signature holds" in ok.stderr, ok.stderr
    # the project's store is untouched by signing
    assert cli(demo, "verify").returncode == 0


def test_an_edit_after_signing_is_named_by_section(demo: Path, tmp_path: Path) -> None:
    priv, pub = _keypair(tmp_path / "keys", "lab")
    report = demo / "reports" / "sim-0001.html"
    signed = tmp_path / "cert.signed.html"
    assert cli(None, "sign", str(report), "--key", str(priv), "-o", str(signed)).returncode == 0
    text = signed.read_text()
    acc = re.search(r'<section id="acc">.*?</section>', text, re.S)
    assert acc is not None
    digit = re.search(r"\d\.\d{3}", acc.group(0))
    assert digit is not None
    i = acc.start() + digit.start()
    edited = text[:i] + ("8" if text[i] != "8" else "7") + text[i + 1 :]
    signed.write_text(edited)
    bad = cli(None, "verify", str(signed), "--pubkey", str(pub))
    assert bad.returncode == 1
    lines = [ln for ln in bad.stderr.splitlines() if ln.startswith("bad ")]
    assert lines == [f"bad {signed}: section 'acc' changed after signing"], bad.stderr
    # removing a section is named too
    gone = re.sub(r'<section id="noise">.*?</section>', "", text, count=1, flags=re.S)
    signed.write_text(gone)
    bad = cli(None, "verify", str(signed), "--pubkey", str(pub))
    assert "section 'noise' was removed after signing" in bad.stderr, bad.stderr


def test_another_key_an_edited_signature_or_no_signature_fail(demo: Path, tmp_path: Path) -> None:
    priv, _pub = _keypair(tmp_path / "keys", "lab")
    _other, other_pub = _keypair(tmp_path / "keys", "other")
    report = demo / "reports" / "sim-0001.html"
    signed = tmp_path / "cert.signed.html"
    assert cli(None, "sign", str(report), "--key", str(priv), "-o", str(signed)).returncode == 0
    bad = cli(None, "verify", str(signed), "--pubkey", str(other_pub))
    assert bad.returncode == 1 and "signed with another key" in bad.stderr, bad.stderr
    text = signed.read_text()
    forged = re.sub(r'"signer": "[^"]*"', '"signer": "someone else"', text, count=1)
    assert forged != text
    signed.write_text(forged)
    bad = cli(None, "verify", str(signed), "--pubkey", str(_pub))
    assert bad.returncode == 1 and "signature block was edited" in bad.stderr, bad.stderr
    unsigned = cli(None, "verify", str(report), "--pubkey", str(_pub))
    assert unsigned.returncode == 1 and "not signed" in unsigned.stderr


def test_a_key_inside_the_project_is_refused_and_nothing_is_written(demo: Path) -> None:
    priv, _ = _keypair(demo / "keys", "inside")
    report = demo / "reports" / "sim-0001.html"
    proc = cli(None, "sign", str(report), "--key", str(priv), "-o", str(demo / "x.html"))
    assert proc.returncode != 0
    line = proc.stderr.strip()
    assert "\n" not in line and "inside the project" in line, line
    assert not (demo / "x.html").exists()
    bad_key = demo.parent / "not-a-key.pem"
    bad_key.write_text("hello")
    proc = cli(None, "sign", str(report), "--key", str(bad_key), "-o", str(demo.parent / "y.html"))
    assert proc.returncode != 0 and "not an unencrypted PEM private key" in proc.stderr
    assert not (demo.parent / "y.html").exists()
