"""Signing key files and the unsigned policy of ``--signing-key-file``."""

from __future__ import annotations

import argparse
import hashlib
from pathlib import Path

import pytest

from companion.errors import UsageError
from companion.link.signing import (
    accept_link_status_only,
    add_signing_argument,
    read_key_file,
    signing_from_key_file,
)


def test_key_file_forms(tmp_path: Path) -> None:
    key = bytes(range(32))
    hex_file = tmp_path / "hex.key"
    hex_file.write_text(key.hex().upper() + "\n")
    phrase_file = tmp_path / "phrase.key"
    phrase_file.write_text("  correct horse battery staple \n")
    assert read_key_file(hex_file) == key
    lower_file = tmp_path / "lower.key"
    lower_file.write_text(key.hex())
    assert read_key_file(lower_file) == key
    assert read_key_file(phrase_file) == hashlib.sha256(b"correct horse battery staple").digest()


def test_bad_key_files_are_usage_errors(tmp_path: Path) -> None:
    empty = tmp_path / "empty.key"
    empty.write_text("\n\n")
    big = tmp_path / "big.key"
    big.write_bytes(b"x" * 5000)
    for path, reason in ((empty, "empty"), (big, "larger"), (tmp_path / "missing.key", "cannot read")):
        with pytest.raises(UsageError, match=reason) as info:
            read_key_file(path)
        assert info.value.exit_code == 2


def test_option_gives_signing_with_strict_policy(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    add_signing_argument(parser)
    assert signing_from_key_file(parser.parse_args([]).signing_key_file) is None
    path = tmp_path / "k"
    path.write_text("secret")
    signing = signing_from_key_file(parser.parse_args(["--signing-key-file", str(path)]).signing_key_file)
    assert signing is not None and signing.key == hashlib.sha256(b"secret").digest()
    assert signing.accept_unsigned is accept_link_status_only
    assert "secret" not in repr(signing) and signing.key.hex() not in repr(signing)
    for kind in ("COMMAND_LONG", "SET_POSITION_TARGET_LOCAL_NED", "JAMMER_BEARING", "SENSOR_LINK"):
        assert not accept_link_status_only(1, 1, kind)
    assert accept_link_status_only(1, 1, "HEARTBEAT") and accept_link_status_only(3, 68, "RADIO_STATUS")
