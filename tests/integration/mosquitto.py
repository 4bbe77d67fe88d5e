"""A real mosquitto broker for the ground-link tests, on a free loopback port with a generated config.

Import the fixtures into a test module (``from mosquitto import broker``); the
broker can be stopped and restarted on the same port mid-test. Persistence is on,
so retained messages and persistent sessions survive a restart, as in production.
"""

from __future__ import annotations

import getpass
import os
import shutil
import socket
import subprocess
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import pytest

__all__ = [
    "ACL_FILE",
    "AUTH_USERS",
    "SHIPPED_CONFIG",
    "Broker",
    "TlsFiles",
    "auth_broker",
    "broker",
    "find_mosquitto",
    "free_port",
    "make_tls_files",
    "tls_broker",
]

ROOT = Path(__file__).resolve().parents[2]
ACL_FILE = ROOT / "deploy" / "mosquitto" / "acl"
SHIPPED_CONFIG = ROOT / "deploy" / "mosquitto" / "mosquitto.conf"
_START_TIMEOUT_S = 10.0


def find_mosquitto() -> str:
    exe = shutil.which("mosquitto") or ("/usr/sbin/mosquitto" if os.access("/usr/sbin/mosquitto", os.X_OK) else None)
    if exe is None:
        raise RuntimeError("mosquitto is not installed (scripts/test.sh installs it: apt-get install mosquitto)")
    return exe


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass(frozen=True)
class TlsFiles:
    ca: Path
    cert: Path
    key: Path


def make_tls_files(directory: Path, *, name: str = "test") -> TlsFiles:
    """A throw-away CA and a server certificate for 127.0.0.1 / localhost signed by it (openssl CLI, EC keys)."""
    directory.mkdir(parents=True, exist_ok=True)
    ca, ca_key = directory / f"{name}-ca.crt", directory / f"{name}-ca.key"
    cert, key, csr = directory / f"{name}-server.crt", directory / f"{name}-server.key", directory / f"{name}.csr"
    ext = directory / f"{name}-ext.cnf"
    ext.write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\n")
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    for cmd in (
        ["req", "-x509", *ec, "-keyout", ca_key, "-out", ca, "-days", "2", "-subj", f"/CN=uavdc {name} CA"],
        ["req", *ec, "-keyout", key, "-out", csr, "-subj", "/CN=127.0.0.1"],
        ["x509", "-req", "-in", csr, "-CA", ca, "-CAkey", ca_key, "-CAcreateserial", "-out", cert, "-days", "2",
         "-extfile", ext],
    ):
        subprocess.run(["openssl", *map(str, cmd)], check=True, capture_output=True)
    return TlsFiles(ca=ca, cert=cert, key=key)


class Broker:
    """One mosquitto process; ``users`` (name → password) turns authentication on, ``acl`` adds an ACL file,
    ``tls`` makes the listener MQTT over TLS."""

    host = "127.0.0.1"

    def __init__(self, workdir: Path, *, users: Mapping[str, str] | None = None, acl: Path | None = None,
                 tls: TlsFiles | None = None, config: str | None = None) -> None:
        self.workdir = workdir
        self.config_override = config
        self.users = dict(users or {})
        self.acl = acl
        self.tls = tls
        self.port = free_port()
        self.log = workdir / "mosquitto.log"
        self._proc: subprocess.Popen[bytes] | None = None
        (workdir / "data").mkdir(exist_ok=True)
        if self.users:
            self._write_passwords()

    @property
    def url(self) -> str:
        return f"{'mqtts' if self.tls else 'mqtt'}://{self.host}:{self.port}"

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def shipped_config(self, tls_port: int) -> str:
        """deploy/mosquitto/mosquitto.conf, with its paths and ports moved into this test's directory."""
        assert self.tls is not None
        text = SHIPPED_CONFIG.read_text()
        etc = "/etc/mosquitto/uavdc/"
        text = (text.replace(f"{etc}passwd", str(self.workdir / "passwd")).replace(f"{etc}acl", str(ACL_FILE))
                .replace(f"{etc}server.crt", str(self.tls.cert)).replace(f"{etc}server.key", str(self.tls.key))
                .replace("listener 1883 127.0.0.1", f"listener {self.port} 127.0.0.1")
                .replace("listener 8883\n", f"listener {tls_port} 127.0.0.1\n")
                .replace("/var/lib/mosquitto/", f"{self.workdir / 'data'}/")
                .replace("log_dest syslog", f"log_dest file {self.log}"))
        assert etc not in text and "listener 1883" not in text and "listener 8883" not in text, text
        return text + f"user {getpass.getuser()}\n"

    def _write_passwords(self) -> None:
        path = self.workdir / "passwd"
        path.write_text("")
        tool = shutil.which("mosquitto_passwd") or "/usr/bin/mosquitto_passwd"
        for name, password in self.users.items():
            subprocess.run([tool, "-b", str(path), name, password], check=True, capture_output=True)
        path.chmod(0o600)

    def _config(self) -> str:
        lines = [
            "per_listener_settings false",
            f"listener {self.port} {self.host}",
            *([f"cafile {self.tls.ca}", f"certfile {self.tls.cert}", f"keyfile {self.tls.key}"] if self.tls else []),
            f"allow_anonymous {'false' if self.users else 'true'}",
            "persistence true",
            f"persistence_location {self.workdir / 'data'}/",
            f"log_dest file {self.log}",
            "log_type error", "log_type warning", "log_type notice", "log_type information",
        ]
        # As root, mosquitto would switch to user "mosquitto", which cannot read the test's files.
        lines.append(f"user {getpass.getuser()}")
        if self.users:
            lines.append(f"password_file {self.workdir / 'passwd'}")
        if self.acl is not None:
            lines.append(f"acl_file {self.acl}")
        return "\n".join(lines) + "\n"

    def start(self) -> None:
        if self.running:
            raise RuntimeError("broker already running")
        conf = self.workdir / "mosquitto.conf"
        conf.write_text(self.config_override if self.config_override is not None else self._config())
        self._proc = subprocess.Popen([find_mosquitto(), "-c", str(conf)], stdout=subprocess.DEVNULL,
                                      stderr=subprocess.PIPE)
        deadline = time.monotonic() + _START_TIMEOUT_S
        while time.monotonic() < deadline:
            if self._proc.poll() is not None:
                err = self._proc.stderr.read().decode() if self._proc.stderr else ""
                log = self.log.read_text() if self.log.exists() else ""
                raise RuntimeError(f"mosquitto exited with {self._proc.returncode}: {err}{log}")
            try:
                with socket.create_connection((self.host, self.port), timeout=0.5):
                    return
            except OSError:
                time.sleep(0.02)
        self.stop()
        raise RuntimeError(f"mosquitto did not listen on port {self.port} within {_START_TIMEOUT_S} s")

    def stop(self) -> None:
        proc, self._proc = self._proc, None
        if proc is None or proc.poll() is not None:
            return
        proc.terminate()  # SIGTERM: mosquitto saves its persistence file and exits
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
        if proc.stderr is not None:
            proc.stderr.close()


@pytest.fixture
def broker(tmp_path: Path) -> Iterator[Broker]:
    """An anonymous broker."""
    b = Broker(tmp_path)
    b.start()
    try:
        yield b
    finally:
        b.stop()


AUTH_USERS = {"ground": "ground-secret", "v1": "v1-secret", "v2": "v2-secret"}


@pytest.fixture
def auth_broker(tmp_path: Path) -> Iterator[Broker]:
    """A broker with password authentication and the shipped ACL (deploy/mosquitto/acl); users in AUTH_USERS."""
    b = Broker(tmp_path, users=AUTH_USERS, acl=ACL_FILE)
    b.start()
    try:
        yield b
    finally:
        b.stop()


@pytest.fixture
def tls_broker(tmp_path: Path) -> Iterator[Broker]:
    """Like ``auth_broker``, but MQTT over TLS; the CA is ``tls_broker.tls.ca``."""
    b = Broker(tmp_path, users=AUTH_USERS, acl=ACL_FILE, tls=make_tls_files(tmp_path / "tls"))
    b.start()
    try:
        yield b
    finally:
        b.stop()
