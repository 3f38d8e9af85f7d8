"""The meshcat server of the live view, on the loopback interface only, and the handle that runs it.

meshcat's own server binds its zmq socket to 127.0.0.1 but its HTTP and websocket port to every
interface, and it outlives a viewer stopped by SIGTERM. :class:`LoopbackServer` runs meshcat's bridge
(:func:`main`, in a subprocess) with both ports on ``127.0.0.1``; the server stops when
:meth:`LoopbackServer.close` is called (the viewer's ``finally``, an ``atexit`` hook) and, whatever
ends the viewer (SIGKILL included), within half a second of its parent process's death: it watches
its parent pid.
"""

from __future__ import annotations

import argparse
import atexit
import os
import selectors
import subprocess
import sys
import tempfile
import time

__all__ = ["LOOPBACK", "LoopbackServer", "main"]

LOOPBACK = "127.0.0.1"
_WATCH_PARENT_MS = 500


class LoopbackServer:
    """A meshcat server subprocess on 127.0.0.1 (its HTTP, websocket and zmq ports).

    Attributes
    ----------
    zmq_url, web_url : str
        ``tcp://127.0.0.1:PORT`` for the visualizer, ``http://127.0.0.1:PORT/static/`` for a browser.
    process : subprocess.Popen

    Raises
    ------
    RuntimeError
        The server did not start within ``timeout`` seconds (its stderr in the message).
    """

    def __init__(self, timeout: float = 30.0):
        self._log = tempfile.TemporaryFile()
        self.process = subprocess.Popen(
            [
                sys.executable,
                "-u",
                "-c",
                "import sys; from pinflex.viz.server import main; sys.exit(main())",
                "--parent",
                str(os.getpid()),
            ],  # fmt: skip
            stdout=subprocess.PIPE,
            stderr=self._log,
            stdin=subprocess.DEVNULL,
            start_new_session=True,  # a terminal's Ctrl-C reaches the viewer, which then stops the server
        )
        atexit.register(self.close)
        try:
            found = self._read_urls(("zmq_url=", "web_url="), timeout)
        except RuntimeError:
            self.close()
            raise
        self.zmq_url, self.web_url = found["zmq_url="], found["web_url="]

    def _read_urls(self, keys: tuple, timeout: float) -> dict:
        """The lines ``key...`` the server prints on starting, read unbuffered until all are in or ``timeout``."""
        deadline = time.monotonic() + timeout
        fd, text, found = self.process.stdout.fileno(), b"", {}
        with selectors.DefaultSelector() as sel:
            sel.register(fd, selectors.EVENT_READ)
            while len(found) < len(keys) and time.monotonic() < deadline:
                if not sel.select(timeout=max(deadline - time.monotonic(), 0.0)):
                    continue
                chunk = os.read(fd, 4096)
                if not chunk:
                    break
                text += chunk
                for line in text.decode("utf-8", "replace").splitlines():
                    found.update((k, line[len(k) :].strip()) for k in keys if line.startswith(k))
        if len(found) == len(keys):
            return found
        self._log.seek(0)
        err = self._log.read().decode("utf-8", "replace").strip()[-2000:]
        raise RuntimeError(f"the meshcat server did not start (exit {self.process.poll()}): {err or 'no output'}")

    @property
    def running(self) -> bool:
        """Whether the server process is alive."""
        return self.process.poll() is None

    def close(self) -> None:
        """Stop the server (SIGTERM, then SIGKILL after 3 s); safe to call twice."""
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(3.0)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        if self.process.stdout is not None:
            self.process.stdout.close()
        self._log.close()
        atexit.unregister(self.close)


def main(argv: list[str] | None = None) -> int:
    """Serve meshcat on 127.0.0.1 (``zmq_url=`` and ``web_url=`` on stdout) until the parent ``--parent`` dies."""
    import signal

    import tornado.ioloop
    from meshcat.servers.zmqserver import ZMQWebSocketBridge

    parser = argparse.ArgumentParser(prog="pinflex.viz.server")
    parser.add_argument("--parent", type=int, required=True, help="stop when this process is gone")
    args = parser.parse_args(argv)

    class LoopbackBridge(ZMQWebSocketBridge):
        def make_app(self):
            app = super().make_app()
            listen = app.listen
            app.listen = lambda port, **kw: listen(port, address=LOOPBACK, **kw)
            return app

    bridge = LoopbackBridge(host=LOOPBACK)
    print(f"zmq_url={bridge.zmq_url}")
    print(f"web_url={bridge.web_url}")
    loop = tornado.ioloop.IOLoop.current()

    def watch_parent():
        if os.getppid() != args.parent:
            loop.stop()

    tornado.ioloop.PeriodicCallback(watch_parent, _WATCH_PARENT_MS).start()
    signal.signal(signal.SIGTERM, lambda *_: loop.add_callback_from_signal(loop.stop))
    try:
        bridge.run()
    except KeyboardInterrupt:
        pass
    return 0
