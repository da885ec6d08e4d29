"""The render-process layout (`datagen render --layout render-process`): one render process per device feeds
the CPU worker processes.

The render process owns the device: it holds the Mitsuba scenes, path-traces, builds the G-buffer, denoises,
renders the sensor passes and answers the sensors' ray casts. The CPU workers (the local engine's pool,
`datagen.worker_pool`, unchanged) do everything else: generate each sample's `Scene` (numpy), draw the sensors,
run the sensor models, encode the row and send it to the parent. A worker's `SampleMaker` gets a
`RemoteRenderer` instead of a `datagen.mitsuba.renderer.Renderer`, so the sample code is the same in both
layouts, and so are the rows (tests/datagen/test_device.py compares the shards byte for byte).

What crosses the boundary, per sample (in `../shared/DESIGN.md`'s terms; the calls a worker makes):
1. `render`: the `Scene` (plain data) and the seeds go in; the `Frame` comes back without its `RayCaster`
   (rgb, depth, normal, instance, semantic, nir_reflectance, K, T_world_cam, rig, distortion): ~10 MB at
   640x480, dominated by the float32 maps (normal 3.7 MB).
2. `passes` (only when a sensor asks for one): the `SensorPass` requests go in, their float32 images come back.
3. `cast`, once per `RayCaster.cast` a sensor makes: origins and directions (float64) go in, `RayHits` come
   back. A sensor's whole ray set is one call (a ToF's grid, a LiDAR's sweep): the call is batched per cast,
   never per ray. It cannot be done ahead: a LiDAR's rays depend on its per-sample draw and a ToF reads the
   live caster.
The render process keeps one `Renderer` (its own scene pool) per connected worker, so a worker's frame stays
loaded for its passes and casts while other workers' frames are rendered. `RemoteRenderer.stats` counts the
calls and bytes of each kind.

Transport: a Unix socket in a private temporary folder (`multiprocessing.connection`, with an authentication
key), one connection per worker; each message is a pickle (protocol 5) whose numpy buffers travel out of band,
raw, behind it, and are received into writable buffers (no copy into the pickle, none out of it).

Faults: the parent restarts a render process that died (`RenderProcess.ensure`). A sample whose passes or casts
were in flight fails that attempt and is retried (`datagen.worker_pool`); a sample's first call (`render`) is
made again on a fresh connection, since the render process holds nothing of that sample yet, so an idle worker's
stale connection costs no attempt. The render process dies with the parent
(PR_SET_PDEATHSIG) and ignores SIGINT, like the workers.
"""

from __future__ import annotations

import os
import pickle
import shutil
import signal
import struct
import tempfile
import threading
import time
import traceback
from dataclasses import fields
from multiprocessing.connection import Client, Listener, wait

import numpy as np

from scenes.frame import Frame, RayHits

CONNECT_TIMEOUT_S = 120.0  # a worker waits this long for the render process to listen (start-up, restart)
_FRAME_FIELDS = tuple(f.name for f in fields(Frame) if f.name not in ("raycaster", "passes"))
_HITS_FIELDS = tuple(f.name for f in fields(RayHits))


# -- messages: a pickle with its buffers out of band ---------------------------------------------------------
def send_msg(conn, obj) -> int:
    """Send `obj`; returns the bytes sent."""
    bufs: list = []
    head = pickle.dumps(obj, protocol=5, buffer_callback=bufs.append)
    raws = [b.raw() for b in bufs]
    meta = struct.pack(f"<I{len(raws)}Q", len(raws), *(r.nbytes for r in raws))
    conn.send_bytes(meta)
    conn.send_bytes(head)
    for r in raws:
        conn.send_bytes(r)
    return len(meta) + len(head) + sum(r.nbytes for r in raws)


def recv_msg(conn):
    """(obj, bytes received); numpy arrays in `obj` own writable buffers."""
    meta = conn.recv_bytes()
    (n,) = struct.unpack_from("<I", meta)
    sizes = struct.unpack_from(f"<{n}Q", meta, 4)
    head = conn.recv_bytes()
    bufs = []
    for size in sizes:
        b = bytearray(size)
        if size:
            got = conn.recv_bytes_into(b)
            if got != size:
                raise EOFError(f"render process message cut short ({got} of {size} bytes)")
        else:
            conn.recv_bytes()
        bufs.append(b)
    return pickle.loads(head, buffers=bufs), len(meta) + len(head) + sum(sizes)


# -- the render process -----------------------------------------------------------------------------------------
class _Client:
    """The render process's state for one connected worker: its own Renderer and its current frame."""

    def __init__(self, variant, threads):
        from datagen.mitsuba.renderer import Renderer

        self.renderer = Renderer(variant=variant, threads=threads)
        self.frame: Frame | None = None

    def handle(self, op: str, args: tuple):
        if op == "render":
            scene, camera, spp, denoise, seed = args
            self.frame = self.renderer.render(scene, camera=camera, spp=spp, denoise=denoise, seed=seed)
            return {k: getattr(self.frame, k) for k in _FRAME_FIELDS}
        if self.frame is None:
            raise RuntimeError(f"render process: {op!r} before any frame was rendered on this connection")
        if op == "passes":
            requests, seed = args
            return self.renderer.render_passes(self.frame, requests, seed=seed)
        if op == "cast":
            origins, directions = args
            hits = self.frame.raycaster.cast(origins, directions)
            return {k: getattr(hits, k) for k in _HITS_FIELDS}
        raise ValueError(f"render process: unknown call {op!r}")


def serve(address: str, authkey: bytes, variant: str | None, threads: int | None, parent_pid: int) -> None:
    """The render process's main loop: accept workers, answer their calls one at a time (the device is one)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from datagen.child_process import die_with_parent

    die_with_parent(parent_pid)
    listener = Listener(address, family="AF_UNIX", authkey=authkey)
    arrived: list = []
    wake_r, wake_w = os.pipe()

    def accept() -> None:
        while True:
            try:
                c = listener.accept()
            except (OSError, EOFError, ValueError):  # a worker that died during the handshake, a bad key
                continue
            arrived.append(c)
            os.write(wake_w, b"x")

    threading.Thread(target=accept, daemon=True, name="render-accept").start()
    clients: dict = {}
    while True:
        ready = wait([wake_r, *clients], timeout=2.0)
        if os.getppid() != parent_pid:
            os._exit(1)
        for c in ready:
            if c == wake_r:
                os.read(wake_r, 4096)
                while arrived:
                    clients[arrived.pop()] = None  # its Renderer is made on its first call
                continue
            try:
                (op, args), _ = recv_msg(c)
            except (EOFError, OSError, pickle.UnpicklingError):  # the worker exited, was retired or killed
                clients.pop(c, None)
                c.close()
                continue
            try:
                if clients[c] is None:
                    clients[c] = _Client(variant, threads)
                reply = ("ok", clients[c].handle(op, args))
            except Exception as e:  # noqa: BLE001 - the worker reports it as the sample's error
                reply = ("error", f"{type(e).__name__}: {e}", traceback.format_exc(limit=8))
            try:
                send_msg(c, reply)
            except (OSError, EOFError):
                clients.pop(c, None)
                c.close()


class RenderProcess:
    """The parent's handle on the render process: start, restart when it died, stop."""

    def __init__(self, ctx, variant: str | None, threads: int | None):
        self._ctx = ctx
        self.variant = variant
        self.threads = threads
        self._dir = tempfile.mkdtemp(prefix="any2full-render-")  # mode 0700: only this user reaches the socket
        self.address = os.path.join(self._dir, "render.sock")
        self.authkey = os.urandom(16)
        self.proc = None
        self.starts = 0

    def connect_info(self) -> tuple[str, bytes]:
        return self.address, self.authkey

    def ensure(self) -> bool:
        """Start the render process if it is not running; True when it had to be (re)started."""
        if self.proc is not None and self.proc.is_alive():
            return False
        if self.proc is not None:
            self.proc.join(0)
        try:
            os.unlink(self.address)  # a dead process's socket file
        except FileNotFoundError:
            pass
        self.proc = self._ctx.Process(target=serve, args=(self.address, self.authkey, self.variant, self.threads,
                                                         os.getpid()), daemon=True, name="datagen-render")
        self.proc.start()
        self.starts += 1
        return True

    def close(self, grace: float = 5.0) -> None:
        if self.proc is not None:
            if self.proc.is_alive():
                self.proc.terminate()
                self.proc.join(grace)
            if self.proc.is_alive():
                self.proc.kill()
                self.proc.join(5.0)
        shutil.rmtree(self._dir, ignore_errors=True)


# -- the worker's side ------------------------------------------------------------------------------------------
class RenderProcessLost(RuntimeError):
    pass


class RemoteRenderer:
    """A `Renderer` stand-in in a CPU worker: `render` and `render_passes` run in the render process.

    stats: {call kind: {"calls", "sent", "received"}} (bytes on the socket, this worker's side)."""

    def __init__(self, address: str, authkey: bytes):
        self.address = address
        self.authkey = authkey
        self._conn = None
        self.stats: dict[str, dict[str, int]] = {}
        self.last_timings: dict = {}

    def _connect(self):
        end = time.monotonic() + CONNECT_TIMEOUT_S
        while True:
            try:
                return Client(self.address, family="AF_UNIX", authkey=self.authkey)
            except (FileNotFoundError, ConnectionRefusedError):
                if time.monotonic() > end:
                    raise RenderProcessLost(f"no render process listening at {self.address} after "
                                            f"{CONNECT_TIMEOUT_S:g} s") from None
                time.sleep(0.05)

    def call(self, op: str, *args):
        if self._conn is None:
            self._conn = self._connect()
        try:
            sent = send_msg(self._conn, (op, args))
            reply, received = recv_msg(self._conn)
        except (EOFError, OSError) as e:
            try:
                self._conn.close()
            except OSError:
                pass
            self._conn = None  # reconnect on the next call (the parent restarts a dead render process)
            raise RenderProcessLost(f"the render process went away during {op!r} ({type(e).__name__})") from None
        s = self.stats.setdefault(op, {"calls": 0, "sent": 0, "received": 0})
        s["calls"] += 1
        s["sent"] += sent
        s["received"] += received
        if reply[0] == "error":
            raise RuntimeError(f"render process: {reply[1]}\n{reply[2]}")
        return reply[1]

    def render(self, scene, camera: int = 0, spp: int = 4, denoise: bool = True, seed: int = 0) -> Frame:
        try:
            d = self.call("render", scene, camera, spp, denoise, seed)
        except RenderProcessLost:
            # a sample's first call holds no state of the render process: after a restart (this worker's
            # connection went stale while it was idle) it is simply made again, charging no attempt
            d = self.call("render", scene, camera, spp, denoise, seed)
        return Frame(**d, raycaster=RemoteRayCaster(self, scene))

    def render_passes(self, frame: Frame, requests, seed: int = 0) -> dict:
        return self.call("passes", list(requests), int(seed))

    def close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None


class RemoteRayCaster:
    """`scenes.frame.RayCaster` of a frame the render process holds: each `cast` is one call there."""

    def __init__(self, renderer: RemoteRenderer, scene):
        self._renderer = renderer
        self._scene = scene

    @property
    def scene(self):
        return self._scene

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> RayHits:
        # arrays go as they are (pickle keeps C / Fortran order; values are what the caster would have read)
        d = self._renderer.call("cast", _wire(np.asarray(origins)), np.asarray(directions))
        return RayHits(**d)


def _wire(o: np.ndarray):
    """A broadcast (stride-0) origin array goes as its one row plus the shape and arrives as the same view."""
    if o.ndim == 2 and len(o) > 1 and o.strides[0] == 0:
        return _Broadcast(np.array(o[0]), o.shape)
    return o


class _Broadcast:
    """A stride-0 (N, 3) origin array on the wire: MitsubaRayCaster.cast traces such a bundle coherently."""

    def __init__(self, row: np.ndarray, shape: tuple):
        self.row = row
        self.shape = tuple(shape)

    def __reduce__(self):
        return (_broadcast, (self.row, self.shape))


def _broadcast(row, shape):
    return np.broadcast_to(row, shape)
