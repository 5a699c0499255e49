"""An authenticated, encrypted rig link: ZeroMQ CURVE on the setpoint PUB (``--curve DIR``).

CURVE (ZMTP 3 CurveZMQ: Curve25519 key exchange, every frame encrypted and
authenticated) makes the bridge's PUB a CURVE server holding ``DIR/server.key_secret``;
a subscriber must know the server's public key (``server.key``) and present a key pair
whose public half is in DIR (``client.key``, or more ``*.key`` files for more
controllers). A ZAP handler (:class:`zmq.auth.thread.ThreadAuthenticator`, a thread that
answers only at connection time, never per message) refuses any other key; a plain
(NULL-mechanism) SUB cannot connect at all. What goes where: the bridge machine keeps
``server.key_secret`` and the clients' ``*.key``; each rig controller gets ``server.key``
and its own ``client.key_secret`` (docs/rig_protocol.md).

:func:`check_link` refuses (before anything binds) a rig link on a non-loopback address
without CURVE unless ``--insecure`` says so: anyone on that network could read the
setpoints, and a second publisher could pass for the bridge.
"""

from __future__ import annotations

import ipaddress
import os
from pathlib import Path
from typing import Any

import zmq

SERVER = "server"
CLIENT = "client"
LINKS = ("none", "plain", "insecure", "curve")
"""How a rig link is secured: no ZeroMQ rig; plain on loopback/ipc; plain on a network
address (``--insecure``); CURVE."""


def key_paths(folder: str | os.PathLike[str]) -> dict[str, Path]:
    """The four certificate files of ``cablesim keys DIR``."""
    d = Path(folder)
    return {"server.key": d / "server.key", "server.key_secret": d / "server.key_secret",
            "client.key": d / "client.key", "client.key_secret": d / "client.key_secret"}


def write_keys(folder: str | os.PathLike[str], force: bool = False) -> dict[str, Path]:
    """Write a server and a client certificate pair (``zmq.auth.create_certificates``)
    into ``folder`` (created, mode 0700; secret files 0600).

    Raises
    ------
    ValueError
        CURVE unavailable in this libzmq, or the files exist (without ``force``).
    """
    import zmq.auth

    if not zmq.has("curve"):
        raise ValueError("this libzmq has no CURVE support (zmq.has('curve') is False)")
    paths = key_paths(folder)
    existing = [p.name for p in paths.values() if p.exists()]
    if existing and not force:
        raise ValueError(f"{folder}: {', '.join(existing)} already exist (--force replaces "
                         f"them; every rig controller then needs the new server.key)")
    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True, mode=0o700)
    for name in (SERVER, CLIENT):
        zmq.auth.create_certificates(d, name)
        os.chmod(d / f"{name}.key_secret", 0o600)
    return paths


def _load(path: Path, secret: bool) -> tuple[bytes, bytes | None]:
    import zmq.auth

    if not path.is_file():
        raise ValueError(f"--curve: {path} does not exist (make the keys with "
                         f"`cablesim keys {path.parent}`)")
    try:
        public, secret_key = zmq.auth.load_certificate(path)
    except (OSError, ValueError) as exc:
        raise ValueError(f"--curve: {path} is not a ZeroMQ certificate ({exc})") from None
    if secret and not secret_key:
        raise ValueError(f"--curve: {path} holds no secret key")
    return public, secret_key


def client_keys(folder: str | os.PathLike[str]) -> set[bytes]:
    """The z85 public keys the ZAP handler accepts: every ``*.key`` in ``folder`` but the
    server's own."""
    import zmq.auth

    d = Path(folder)
    out = set()
    for path in sorted(d.glob("*.key")):
        if path.name == "server.key":
            continue
        public, _ = zmq.auth.load_certificate(path)
        if public:
            out.add(public)
    return out


def is_loopback(host: str) -> bool:
    """Whether ``host`` is ``localhost`` or a loopback IP literal (127.0.0.0/8, ::1);
    any other name counts as remote (it could resolve anywhere)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def is_loopback_endpoint(endpoint: str) -> bool:
    """Whether a ZeroMQ endpoint stays on this machine: ``ipc://``/``inproc://``, or TCP
    on localhost / a loopback IP literal."""
    if endpoint.startswith(("ipc://", "inproc://")):
        return True
    host = endpoint.removeprefix("tcp://").rpartition(":")[0].strip("[]")
    return is_loopback(host)


def check_link(url: str, endpoint: str, curve: str | None, insecure: bool) -> str:
    """The link kind (:data:`LINKS`) of the rig URL ``url`` bound at ``endpoint``;
    refuses a plain link on a network address (one-line ValueError) unless ``insecure``.
    Called before the socket exists."""
    if curve:
        if not zmq.has("curve"):
            raise ValueError("--curve: this libzmq has no CURVE support")
        if endpoint.startswith(("ipc://", "inproc://")):
            raise ValueError(f"--curve applies to TCP rig links; {url} is a local socket "
                             f"(protected by its file permissions)")
        return "curve"
    if is_loopback_endpoint(endpoint):
        return "plain"
    if insecure:
        return "insecure"
    raise ValueError(f"--rig {url}: a plain rig link on a network address lets anyone on "
                     f"it read the setpoints; use --curve DIR (keys: cablesim keys DIR) or "
                     f"--insecure")


class CurveServer:
    """The CURVE server side of a PUB: its keys and the ZAP authenticator.

    Parameters
    ----------
    folder : str or Path
        The ``cablesim keys`` folder: ``server.key_secret`` and the clients' ``*.key``.
    context : zmq.Context
        The context of the socket (the ZAP handler is per context).
    """

    def __init__(self, folder: str | os.PathLike[str], context: zmq.Context[Any]) -> None:
        from zmq.auth.thread import ThreadAuthenticator

        paths = key_paths(folder)
        self.public, self.secret = _load(paths["server.key_secret"], secret=True)
        allowed = client_keys(folder)
        if not allowed:
            raise ValueError(f"--curve {folder}: no client public key (*.key) to admit")
        self.allowed = allowed
        self.denied = 0
        self.admitted = 0
        self._auth = ThreadAuthenticator(context)
        self._auth.start()
        self._auth.configure_curve_callback(domain="*", credentials_provider=self)

    def callback(self, domain: str, key: bytes) -> bool:
        """The ZAP decision for a client's z85 public key (the authenticator's thread)."""
        ok = key in self.allowed
        if ok:
            self.admitted += 1
        else:
            self.denied += 1
        return ok

    def secure(self, socket: zmq.Socket[Any]) -> None:
        """Make ``socket`` a CURVE server with the server's keys (before bind)."""
        socket.curve_secretkey = self.secret
        socket.curve_publickey = self.public
        socket.curve_server = True

    def close(self) -> None:
        """Stop the ZAP handler."""
        self._auth.stop()


def secure_client(socket: zmq.Socket[Any], folder: str | os.PathLike[str],
                  client: str = CLIENT) -> None:
    """Make ``socket`` a CURVE client of the bridge (before connect): its key pair
    ``FOLDER/CLIENT.key_secret`` and the server's public key ``FOLDER/server.key``
    (what a rig controller in Python does; the C version is in docs/rig_protocol.md)."""
    d = Path(folder)
    public, secret = _load(d / f"{client}.key_secret", secret=True)
    server_public, _ = _load(d / "server.key", secret=False)
    socket.curve_secretkey = secret
    socket.curve_publickey = public
    socket.curve_serverkey = server_public
