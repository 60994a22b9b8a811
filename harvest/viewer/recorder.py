"""A meshcat scene recorded without a server, then written as one HTML file or served live.

``SceneRecorder`` stands in for meshcat's ViewerWindow and keeps the scene tree the way
meshcat's server does. ``static_html`` inlines meshcat's viewer script and every command (no
external references). ``serve`` starts a meshcat server subprocess that this process owns,
replays the scene into it and always stops it: on Ctrl-C, on SIGTERM, and on Linux when this
process dies (PR_SET_PDEATHSIG), since meshcat's own server outlives its parent.
"""

from __future__ import annotations

import base64
import contextlib
import ctypes
import html as html_lib
import os
import select
import signal
import subprocess
import sys
import threading
import time
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import umsgpack

from harvest.errors import HarvestError

with warnings.catch_warnings():  # meshcat's server module imports pyzmq's deprecated ioloop shim
    warnings.simplefilter("ignore", DeprecationWarning)
    import meshcat
    from meshcat.animation import Animation
    from meshcat.servers.tree import SceneTree, find_node, walk
    from pinocchio.visualize import MeshcatVisualizer

__all__ = ["Animation", "MeshcatVisualizer", "SceneRecorder", "serve", "static_html"]
Command = tuple[str, str, bytes]
"""(type, path, msgpack payload), as meshcat's ZMQ protocol carries it."""
MAIN_JS = Path(meshcat.__file__).parent / "viewer" / "dist" / "main.min.js"


class SceneRecorder:
    """A meshcat window that records: pass it as ``meshcat.Visualizer(window=...)``."""

    def __init__(self) -> None:
        self.tree = SceneTree()
        self.animation: Command | None = None

    def send(self, command) -> None:
        data = command.lower()
        cmd = (data["type"], data["path"], umsgpack.packb(data))
        node = find_node(self.tree, [p for p in data["path"].split("/") if p])
        if cmd[0] == "set_object":
            node.object, node.properties = cmd, []
        elif cmd[0] == "set_transform":
            node.transform = cmd
        elif cmd[0] == "set_property":
            node.properties.append(cmd)
        elif cmd[0] == "set_animation":
            self.animation = cmd
        else:
            raise ValueError(f"unsupported meshcat command {cmd[0]!r}")

    def visualizer(self) -> meshcat.Visualizer:
        """A meshcat Visualizer (root path /meshcat) whose commands this recorder keeps."""
        return meshcat.Visualizer(window=self)

    def commands(self) -> Iterator[Command]:
        """Objects before their properties and transforms; the animation last (it needs its targets)."""
        for node in walk(self.tree):
            if node.object is not None:
                yield node.object
            yield from node.properties
            if node.transform is not None:
                yield node.transform
        if self.animation is not None:
            yield self.animation


def static_html(scene: SceneRecorder, title: str, info: list[str]) -> str:
    """One self-contained page; ``page.html#t=1.5`` freezes the animation at 1.5 s."""
    cmds = ",\n".join(f'"{base64.b64encode(c[2]).decode()}"' for c in scene.commands())
    return _HTML.format(title=html_lib.escape(title), info="<br>".join(html_lib.escape(s) for s in info),
                        mainjs=MAIN_JS.read_text(), commands=cmds)


_HTML = """<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>{title}</title>
<style>
body {{ margin: 0; }}
#meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
#harvest-info {{ position: absolute; left: 10px; top: 8px; padding: 6px 10px; color: #fff;
  font: 13px/1.4 sans-serif; background: rgba(20, 20, 30, 0.65); border-radius: 4px; pointer-events: none; }}
</style></head>
<body>
<div id="meshcat-pane"></div>
<div id="harvest-info">{info}</div>
<script>{mainjs}</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
var commands = [
{commands}
];
for (var i = 0; i < commands.length; i++) {{
  var s = atob(commands[i]), a = new Uint8Array(s.length);
  for (var j = 0; j < s.length; j++) a[j] = s.charCodeAt(j);
  viewer.handle_command_bytearray(a);
}}
var m = /[#&]t=([0-9.]+)/.exec(location.hash);
if (m && viewer.animator.actions.length) {{ viewer.animator.pause(); viewer.animator.seek(parseFloat(m[1])); }}
</script>
</body>
</html>
"""


_PRCTL = ctypes.CDLL(None).prctl if sys.platform.startswith("linux") else None  # resolved before any fork


def _pdeathsig() -> None:  # runs in the child between fork and exec: die with the parent
    with contextlib.suppress(Exception):
        if _PRCTL is not None:
            _PRCTL(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def start_server(timeout: float = 30.0) -> tuple[subprocess.Popen, str, str]:
    """(process, zmq_url, web_url) of a fresh meshcat server (it picks free ports from 6000/7000)."""
    proc = subprocess.Popen(
        [sys.executable, "-u", "-m", "meshcat.servers.zmqserver"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, start_new_session=True,  # Ctrl-C is ours to handle
        preexec_fn=_pdeathsig if _PRCTL is not None else None,
    )
    assert proc.stdout is not None
    buf, urls, deadline = b"", {}, time.monotonic() + timeout
    while "web_url" not in urls:
        if proc.poll() is not None or time.monotonic() > deadline:
            stop_server(proc)
            raise HarvestError(f"the meshcat server did not start within {timeout:.0f} s (exit code {proc.returncode})")
        if select.select([proc.stdout], [], [], 0.2)[0]:
            buf += os.read(proc.stdout.fileno(), 4096)
            for line in buf.decode(errors="replace").splitlines():
                key, _, value = line.strip().partition("=")
                if key in ("zmq_url", "web_url") and value:
                    urls[key] = value
    return proc, urls["zmq_url"], urls["web_url"]


def stop_server(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.wait()


def serve(scene: SceneRecorder, *, block: bool = True, open_browser: bool = False) -> str:
    """Serve ``scene`` live and print its URL. ``block``: until Ctrl-C or SIGTERM, then stop the
    server; otherwise return at once and stop it when this process exits."""
    import zmq

    proc, zmq_url, web_url = start_server()
    keep = False  # True once the server is handed to atexit
    try:
        sock: Any = zmq.Context.instance().socket(zmq.REQ)
        sock.connect(zmq_url)
        for kind, path, data in scene.commands():
            sock.send_multipart([kind.encode(), path.encode(), data])
            sock.recv()
        sock.close(linger=0)
        print(f"harvest view: meshcat at {web_url}" + ("  (Ctrl-C to stop)" if block else ""), flush=True)
        if open_browser:
            import webbrowser

            webbrowser.open(web_url, new=2)
        if not block:
            import atexit

            atexit.register(stop_server, proc)
            keep = True
            return web_url
        main = threading.current_thread() is threading.main_thread()
        old = signal.signal(signal.SIGTERM, _interrupt) if main else None
        # Ctrl-C stops the server even when whoever started us left SIGINT ignored (an ignored
        # signal is inherited across exec, and Python then installs no handler of its own)
        old_int = signal.signal(signal.SIGINT, signal.default_int_handler) if main else None
        try:
            while proc.poll() is None:
                time.sleep(0.25)
            raise HarvestError(f"the meshcat server exited unexpectedly (code {proc.returncode})")
        except KeyboardInterrupt:
            return web_url
        finally:
            if main:
                signal.signal(signal.SIGTERM, old)
                signal.signal(signal.SIGINT, old_int)
    finally:
        if not keep:
            stop_server(proc)


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt
