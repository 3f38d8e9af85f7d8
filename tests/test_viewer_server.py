"""The live viewer's server: it listens on the loopback interface only (HTTP, websocket and zmq) and is gone
after the viewer stops, whatever stops it (close, an exception, SIGTERM to ``pinflex view``, SIGKILL)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pinflex.viz.live import MeshcatScene

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="reads the socket tables of /proc")


def _listening(pid: int) -> list[tuple[str, int]]:
    """``(address, port)`` of every TCP socket process ``pid`` listens on (from /proc)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    found = []
    for table, width in (("/proc/net/tcp", 8), ("/proc/net/tcp6", 32)):
        if not Path(table).exists():
            continue
        for row in Path(table).read_text().splitlines()[1:]:
            cols = row.split()
            if cols[3] == "0A" and cols[9] in inodes:  # LISTEN
                addr, port = cols[1].split(":")
                if width == 8:
                    host = socket.inet_ntop(socket.AF_INET, bytes.fromhex(addr)[::-1])
                else:
                    raw = b"".join(bytes.fromhex(addr[i : i + 8])[::-1] for i in range(0, 32, 8))
                    host = socket.inet_ntop(socket.AF_INET6, raw)
                found.append((host, int(port, 16)))
    return found


def _gone(pid: int, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        try:  # a zombie of ours: reap it
            if os.waitpid(pid, os.WNOHANG)[0] == pid:
                return True
        except ChildProcessError:
            if Path(f"/proc/{pid}/stat").exists() and Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z":
                return True
        time.sleep(0.05)
    return False


def _refused(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(2.0)
        return s.connect_ex(("127.0.0.1", port)) != 0


def test_the_viewer_listens_on_loopback_only_and_close_stops_it():
    scene = MeshcatScene()
    try:
        pid = scene.server.process.pid
        ports = _listening(pid)
        web_port = int(scene.url.split(":")[2].split("/")[0])
        zmq_port = int(scene.server.zmq_url.rsplit(":", 1)[1])
        assert {p for _, p in ports} == {web_port, zmq_port}, ports
        assert all(host == "127.0.0.1" for host, _ in ports), ports  # not 0.0.0.0, not [::]
        assert scene.url.startswith("http://127.0.0.1:") and scene.server.zmq_url.startswith("tcp://127.0.0.1:")
        with socket.create_connection(("127.0.0.1", web_port), timeout=5) as s:  # it does serve
            s.sendall(b"GET /static/ HTTP/1.0\r\n\r\n")
            assert s.recv(12).startswith(b"HTTP/1.")
    finally:
        scene.close()
    assert _gone(pid) and not scene.server.running and _refused(web_port)
    scene.close()  # twice is harmless


def test_an_exception_in_the_viewer_stops_its_server():
    with pytest.raises(RuntimeError, match="boom"):
        with MeshcatScene() as scene:
            pid = scene.server.process.pid
            raise RuntimeError("boom")
    assert _gone(pid)


def _server_of(pid: int, timeout: float = 60.0) -> int:
    """The pid of the meshcat server started by process ``pid``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid and _listening(int(stat.parent.name)):
                return int(stat.parent.name)
        time.sleep(0.1)
    raise AssertionError(f"process {pid} started no server")


def test_sigterm_to_pinflex_view_stops_its_server():
    proc = subprocess.Popen([sys.executable, "-m", "pinflex.cli", "view", "models/cantilever.urdf"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        server = _server_of(proc.pid)
        ports = [p for _, p in _listening(server)]
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 143, err
    assert "on this machine only" in err and "http://127.0.0.1:" in err and "Traceback" not in err, err
    assert _gone(server) and all(_refused(p) for p in ports)


def test_the_server_stops_when_its_viewer_is_killed():
    code = "import time; from pinflex.viz.live import MeshcatScene; s = MeshcatScene(); print('up', flush=True); time.sleep(600)"
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "up"
        server = _server_of(proc.pid)
        proc.kill()  # no handler, no atexit: the server watches its parent
        proc.wait(10)
        assert _gone(server, timeout=10)
    finally:
        proc.kill()
