"""Proposals over OpenIGTLink, so 3D Slicer (OpenIGTLinkIF) or a robot can take them.

Each proposal is two messages to every connected client: a TRANSFORM (device
``ProbeTarget``) whose rotation is the proposed probe orientation (the translation is
zero: no sensor of the rig measures the probe's position), and a STRING (device
``GuideQuality``) holding JSON: ``{"q": proposed Q, "q_current": Q now, "wrench":
[6 numbers], "accepted": true|false, "sampler": name, "advice": the proposal in words
("stay: no better pose within reach" when staying), "why": which test decided,
"turn": {"tilt_deg", "toward", "pitch_deg", "roll_deg", "twist_deg", "total_deg"},
"margin": {"passes", "gain_mean", "gain_low", ...} or null}`` (usdemo.guide.decision).

The server binds to 127.0.0.1 unless another address is given. pyigtl packs the
messages; the socket is written directly (pyigtl's own server silently drops the oldest
of 100 queued messages when a client is slow, and installs signal handlers).
"""

from __future__ import annotations

import json
import socket
import threading

import numpy as np

from usdemo.errors import ConfigError

TRANSFORM_DEVICE = "ProbeTarget"
STRING_DEVICE = "GuideQuality"
DEFAULT_PORT = 18945  # one above PLUS's 18944, which a rig may be reading from


def transform_matrix(quat_wxyz) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(np.asarray(quat_wxyz, dtype=np.float64), scalar_first=True).as_matrix()
    return m


class ProposalSender:
    """A small OpenIGTLink server that sends each proposal to all its clients."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1"):
        try:
            import pyigtl
        except ImportError:
            raise ConfigError("sending proposals over OpenIGTLink needs pyigtl: pip install 'usdemo[igtl]'") from None
        self._pyigtl = pyigtl
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._sock.bind((host, int(port)))
        except OSError as exc:
            self._sock.close()
            raise ConfigError(f"cannot listen for OpenIGTLink clients on {host}:{port} ({exc.strerror}); "
                              "pick another --igtl-port") from None
        self._sock.listen(4)
        self._sock.settimeout(0.1)
        self._clients: list[socket.socket] = []
        self._lock = threading.Lock()
        self._halt = threading.Event()
        self.sent = 0
        self._thread = threading.Thread(target=self._accept, name="usdemo guide igtl", daemon=True)
        self._thread.start()

    @property
    def address(self) -> tuple[str, int]:
        return self._sock.getsockname()[:2]

    @property
    def clients(self) -> int:
        with self._lock:
            return len(self._clients)

    def _accept(self) -> None:
        while not self._halt.is_set():
            try:
                conn, _ = self._sock.accept()
            except (TimeoutError, socket.timeout):
                continue
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._clients.append(conn)

    def messages(self, decision) -> list:
        """The two messages of one proposal: ``decision`` is a Decision or its JSON (``Decision.to_dict``, as the
        window's live guidance process returns it)."""
        d = decision if isinstance(decision, dict) else decision.to_dict()
        p = d["proposed"]
        text = json.dumps({"q": round(float(p["q"]), 6), "q_current": round(float(d["current"]["q"]), 6),
                           "wrench": [round(float(v), 6) for v in p["wrench"]], "accepted": bool(d["accepted"]),
                           "sampler": d["sampler"], "advice": d["advice"], "why": d["why"], "turn": d["turn"],
                           "margin": d["margin"]})
        return [self._pyigtl.TransformMessage(transform_matrix(p["quat_wxyz"]), device_name=TRANSFORM_DEVICE),
                self._pyigtl.StringMessage(text, device_name=STRING_DEVICE)]

    def send(self, decision) -> int:
        """Send one proposal (a Decision or its JSON) to every client; returns how many clients got it."""
        payload = b"".join(m.pack() for m in self.messages(decision))
        delivered = 0
        with self._lock:
            for conn in list(self._clients):
                try:
                    conn.sendall(payload)
                    delivered += 1
                except OSError:  # the client went away
                    self._clients.remove(conn)
                    conn.close()
        self.sent += 1
        return delivered

    def close(self) -> None:
        self._halt.set()
        self._thread.join(1.0)
        with self._lock:
            for conn in self._clients:
                conn.close()
            self._clients.clear()
        self._sock.close()

    def __enter__(self) -> ProposalSender:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class SenderSwitch:
    """An OpenIGTLink output a view can switch on and off while a live loop runs.

    The view says what it wants from its own thread (:meth:`want`, never blocking); the
    loop's thread opens or closes the :class:`ProposalSender` at its next proposal and
    sends through it, so the socket is only ever touched by one thread. A port that cannot
    be listened on switches it off again and leaves the reason in :attr:`error`. It has the
    ``send`` / ``sent`` / ``address`` of a ProposalSender, so the live loop takes either.
    """

    def __init__(self, on: bool = False, port: int = DEFAULT_PORT, host: str = "127.0.0.1"):
        self._lock = threading.Lock()
        self._want = (bool(on), int(port))
        self._host = host
        self._sender: ProposalSender | None = None
        self.sent = 0
        self.address: tuple[str, int] | None = None  # where it listens (or last listened)
        self.error = ""

    def want(self, on: bool, port: int | None = None) -> None:
        with self._lock:
            self._want = (bool(on), self._want[1] if port is None else int(port))
            if on:
                self.error = ""

    @property
    def on(self) -> bool:
        """Listening now (the loop has applied the last :meth:`want`)."""
        return self._sender is not None

    def _apply(self) -> None:
        with self._lock:
            on, port = self._want
        if on and self._sender is None:
            try:
                self._sender = ProposalSender(port, self._host)
            except ConfigError as exc:
                with self._lock:
                    self._want = (False, port)
                    self.error = str(exc)
                return
            self.address = self._sender.address
        elif not on and self._sender is not None:
            self._sender.close()
            self._sender = None

    def send(self, decision) -> int:
        """Apply the last wish, then send the proposal if switched on; returns how many clients got it."""
        self._apply()
        if self._sender is None:
            return 0
        delivered = self._sender.send(decision)
        self.sent += 1
        return delivered

    def close(self) -> None:
        self.want(False)
        self._apply()
