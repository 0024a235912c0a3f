"""Live output while tracking: the viewer fed over a WebSocket (:mod:`wtrack.live.websocket`) and the VMC protocol
over OSC/UDP (:mod:`wtrack.live.vmc`). Both need the ``live`` extra (``pip install "wtrack[live]"``: websockets,
python-osc); these constructors say so in one line when it is missing."""

from __future__ import annotations


def vmc_sender(skeleton, fps: float, target: str, people: int = 4):
    """A :class:`wtrack.live.vmc.VMCSender` for ``target`` = ``HOST:PORT`` (or ``PORT``, on 127.0.0.1)."""
    host, port = parse_address(target, "--vmc", default_host="127.0.0.1")
    try:
        from .vmc import VMCSender
    except ImportError:
        raise ValueError("--vmc needs the python-osc package: pip install 'wtrack[live]'") from None
    return VMCSender(skeleton, fps, host, port, people=people)


def live_server(skeleton, camera, fps: float, target: str, title: str = "wtrack live"):
    """A :class:`wtrack.live.websocket.LiveServer` listening on ``target`` = ``[HOST:]PORT``."""
    host, port = parse_address(target, "--serve", default_host="127.0.0.1")
    from .websocket import LiveServer

    return LiveServer(skeleton, camera, fps, host=host, port=port, title=title)


def parse_address(text: str, option: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """``HOST:PORT``, ``:PORT`` or ``PORT`` → (host, port); ValueError naming ``option`` otherwise."""
    host, sep, port = str(text).rpartition(":")
    if not sep:
        host, port = "", text
    host = host.strip("[]") or default_host
    try:
        value = int(port)
    except ValueError:
        raise ValueError(f"{option} {text}: expected HOST:PORT or PORT (e.g. 127.0.0.1:39539)") from None
    if not 0 <= value <= 65535:
        raise ValueError(f"{option} {text}: port {value} is outside 0-65535")
    return host, value
