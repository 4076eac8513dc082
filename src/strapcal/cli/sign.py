"""``strapcal sign``: an Ed25519 signature block on a certificate (see strapcal.report.signing)."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from strapcal.cli._common import fail, help_text

__all__ = ["register"]


def sign_cmd(
    report: Path = typer.Argument(..., metavar="REPORT", help="The certificate (HTML) to sign."),
    key: Path = typer.Option(
        ..., "--key", metavar="FILE", help="PEM Ed25519 private key, kept outside the project."
    ),
    out: Path = typer.Option(
        None, "-o", "--out", metavar="FILE", help="Signed copy (default: REPORT.signed.html)."
    ),
    signer: str = typer.Option("", "--signer", metavar="NAME", help="Who signs (shown)."),
) -> None:
    """Sign a certificate: write a copy with an Ed25519 signature block.

    The signature covers the sha256 of the certificate and of each of its sections; the signed
    copy is the certificate byte for byte plus that block. The copy goes beside REPORT (the
    published certificate in reports/ is the pipeline's and is rewritten by a run). The key is
    read, never copied: it must live outside the project.

    Make a key once with openssl:
    $ openssl genpkey -algorithm ed25519 -out ~/keys/lab.pem
    $ openssl pkey -in ~/keys/lab.pem -pubout -out ~/keys/lab.pub.pem

    Examples:
    $ strapcal sign reports/imu-7.html --key ~/keys/lab.pem --signer "QA, J. Doe"
    $ strapcal verify reports/imu-7.signed.html --pubkey ~/keys/lab.pub.pem
    """
    from strapcal.errors import StrapcalError
    from strapcal.pipeline.store import atomic_write_bytes
    from strapcal.report.signing import project_root_of, sign_certificate

    dest = out or report.with_name(report.name.removesuffix(".html") + ".signed.html")
    root = project_root_of(report)
    if root is not None and key.resolve().is_relative_to(root):
        fail(
            f"{key}: the private key is inside the project {root}; keep it outside (it would be "
            "committed or published with the project)"
        )
    try:
        text = report.read_text(encoding="utf-8")
        pem = key.read_bytes()
    except (OSError, UnicodeDecodeError) as exc:
        fail(f"cannot read {exc.filename if isinstance(exc, OSError) else report}: {exc}")
    try:
        signed = sign_certificate(text, pem, key_source=str(key), signer=signer)
    except StrapcalError as exc:
        fail(str(exc))
    try:
        atomic_write_bytes(dest, signed.encode("utf-8"))
    except OSError as exc:
        fail(f"cannot write {dest}: {exc.strerror or exc}")
    print(f"signed {report} -> {dest}", file=sys.stderr)


def register(app: typer.Typer) -> None:
    """Add ``sign`` to ``app``."""
    app.command("sign", help=help_text(sign_cmd.__doc__))(sign_cmd)
