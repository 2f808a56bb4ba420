"""A small Python client for fluorod (docs/PROTOCOL.md).

Needs only the standard library, ``websockets`` (10.4, its asyncio API) and ``numpy``. The
WebSocket runs on an asyncio loop on a thread of its own; everything here is a plain blocking
API, safe to call from any thread.

REST::

    from fluoro_client import Client, FluoroError, Session

    client = Client("http://127.0.0.1:8080", token=None)   # token: fluorod --auth-token-file
    client.volumes()                                       # [{"id": "phantom", ...}]
    info = client.create_session({"detector": {"cols": 256, "rows": 256}, "format": "float32"})
    client.update_session(info["id"], {"fps": 10})         # PATCH
    client.delete_session(info["id"])
    one = client.render({"pose": {"primary_deg": 30}, "format": "float32"})
    one.image                                              # float32 (rows, cols): line integrals

    try:
        client.create_session({"volume": "nope"})
    except FluoroError as e:
        print(e.status, e.code, e.field, e.message)        # 404 not_found volume ...

A session's stream::

    with Session(client, {"format": "float32", "fps": 15}, recreate=True) as s:
        seq = s.pose(primary_deg=30, secondary_deg=-10)    # each control gets the next seq
        frame = s.wait_frame(min_seq=seq)                  # the first frame that reflects it
        frame.image                                        # numpy (height, width)
        frame.header.projection                            # 3x4: LPS mm -> pixel
        frame.latency_ms                                   # pose-to-frame latency
        s.inject(label=3, rate_ml_s=4, duration_s=2)
        s.wait_event("injection")                          # events are JSON dicts
        s.devices([{"id": "wire", "kind": "guidewire", "diameter_mm": 0.89,
                    "points": [[0, 0, -100], [0, 0, -50]]}])
        s.device_points("wire", [[0, 0, -100], [0, 0, -40]])   # as a binary FLDP message

Frames: ``Frame.image`` is a float32 array of line integrals p (I/I0 = exp(-p)) for the
``float32`` format, the uint16 display image for ``raw16``, the uint8 display image for
``h264`` (decoded with PyAV, Debian's python3-av, imported only for h264), and the encoded bytes
for ``jpeg`` and ``png16`` (``Frame.payload`` always holds the payload as received).

Controls are not validated here: the server refuses a bad one with an ``error`` event naming
the field (``wait_event("error", seq=seq)``); the stream goes on. Non-finite numbers are not
JSON, so ``pose(primary_deg=float("nan"))`` raises ValueError before anything is sent.

With ``recreate=True``, a socket that ends without ``close()`` (the session was deleted or
reaped, the node died) makes the client create the session again through the same URL, with
the settings and pose it last sent (less those the server refused; one it never answered, as
over ``--max-controls-per-s``, counts as applied), reopen the socket and report an event
``{"type": "recreated", "message", "id", "was"}``. It retries every 200 ms for
``give_up_s``, like the C++ client's ``SessionClient::Options::recreate``.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import copy
import dataclasses
import json
import os
import ssl
import struct
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import numpy as np
import websockets
import websockets.exceptions

__all__ = [
    "Client",
    "FluoroError",
    "Frame",
    "FrameHeader",
    "H264Decoder",
    "ProtocolError",
    "Render",
    "Session",
    "SessionClosed",
    "decode_frame",
    "decode_image",
    "encode_device_points",
    "project",
]

PROTOCOL_VERSION = 1
FORMATS = {1: "jpeg", 2: "png16", 3: "raw16", 4: "float32", 5: "h264"}
KEY_FRAME = 1  # the header's flags: an h264 IDR, where a decoder can start

# The frame header (docs/PROTOCOL.md, "frames"; protocol/src/messages.cpp encode): magic,
# version, format, frame, capture_us, last_seq, render_us, encode_us, width, height,
# payload_bytes, flags, then the 3x4 projection as 12 doubles.
_HEADER = struct.Struct("<4sHHQQQIIIIII12d")
HEADER_BYTES = _HEADER.size  # 152
# The FLDP point update: magic, version, id length, reserved, seq, point count; then the id,
# zero padding to a multiple of 4, and the points as float32 triples.
_FLDP = struct.Struct("<4sHBBQI")


class FluoroError(Exception):
    """A refusal: the HTTP status and the error body's code, field and message."""

    def __init__(self, status: int, code: str, field: str, message: str) -> None:
        super().__init__(f"HTTP {status}{' ' + code if code else ''}: "
                         f"{field + ': ' if field else ''}{message}")
        self.status = status
        self.code = code
        self.field = field
        self.message = message


class ProtocolError(ValueError):
    """Bytes that are not a frame of this protocol."""


class SessionClosed(Exception):
    """The session's stream has ended (close(), or a loss that was not recreated)."""


@dataclasses.dataclass(frozen=True)
class FrameHeader:
    version: int
    format: str  # jpeg, png16, raw16 or float32
    frame: int  # frame number in the session (gaps: frames replaced unsent)
    capture_us: int  # server steady clock when the render finished
    last_seq: int  # the last control message this frame reflects
    render_us: int
    encode_us: int
    width: int
    height: int
    payload_bytes: int
    projection: np.ndarray  # 3x4, LPS mm -> pixel (docs/GEOMETRY.md)
    key: bool = False  # h264: an IDR, where a decoder can start


@dataclasses.dataclass(frozen=True)
class Frame:
    header: FrameHeader
    payload: bytes
    image: np.ndarray | bytes | None  # decode_image(), or h264's picture (None before an IDR)
    received_s: float  # time.monotonic() on arrival
    # Pose-to-frame latency: set on the first frame that reflects a control this client sent,
    # from that control's send time to this frame's arrival.
    latency_ms: float | None


@dataclasses.dataclass(frozen=True)
class Render:
    """One image of POST /v1/render."""

    format: str
    width: int
    height: int
    render_ms: float
    projection: np.ndarray  # 3x4
    payload: bytes
    image: np.ndarray | bytes


def decode_frame(message: bytes) -> tuple[FrameHeader, bytes]:
    """A binary WebSocket message as its header and payload. Raises ProtocolError."""
    if len(message) < HEADER_BYTES:
        raise ProtocolError(f"frame of {len(message)} bytes is shorter than its header")
    fields = _HEADER.unpack_from(message)
    magic, version, fmt = fields[0], fields[1], fields[2]
    if magic != b"FLRO":
        raise ProtocolError("magic: not a Fluoro frame")
    if version != PROTOCOL_VERSION:
        raise ProtocolError(f"version: protocol version {version} is not {PROTOCOL_VERSION}")
    if fmt not in FORMATS:
        raise ProtocolError(f"format: unknown pixel format {fmt}")
    header = FrameHeader(
        version=version,
        format=FORMATS[fmt],
        frame=fields[3],
        capture_us=fields[4],
        last_seq=fields[5],
        render_us=fields[6],
        encode_us=fields[7],
        width=fields[8],
        height=fields[9],
        payload_bytes=fields[10],
        projection=np.array(fields[12:], dtype=np.float64).reshape(3, 4),
        key=bool(fields[11] & KEY_FRAME),
    )
    if fields[11] & ~KEY_FRAME:
        raise ProtocolError(f"flags: unknown flags {fields[11]}")
    if len(message) - HEADER_BYTES != header.payload_bytes:
        raise ProtocolError(
            f"payload_bytes: header says {header.payload_bytes} bytes, "
            f"frame holds {len(message) - HEADER_BYTES}")
    return header, bytes(message[HEADER_BYTES:])


def decode_image(fmt: str, width: int, height: int, payload: bytes) -> np.ndarray | bytes:
    """float32: the line integrals, float32 (height, width); raw16: the display image, uint16
    (height, width); jpeg and png16: the encoded bytes, unchanged."""
    dtype = {"float32": "<f4", "raw16": "<u2"}.get(fmt)
    if dtype is None:
        return payload
    pixels = np.frombuffer(payload, dtype=dtype)
    if pixels.size != width * height:
        raise ProtocolError(f"{fmt} payload of {len(payload)} bytes is not {width}x{height}")
    return pixels.reshape(height, width).astype(dtype[1:])  # native order, writable


class H264Decoder:
    """One h264 stream's decoder (PyAV): feed it every frame's payload in order. The display
    image as uint8 (height, width), cropped from the stream's even-sized picture; None while
    it has no picture (before the stream's first IDR)."""

    def __init__(self) -> None:
        import av  # Debian's python3-av; only h264 needs it
        self._av = av
        self._codec = av.CodecContext.create("h264", "r")
        self._codec.thread_count = 1  # no frame threads: a picture for each access unit

    def decode(self, payload: bytes, width: int, height: int) -> np.ndarray | None:
        try:
            pictures = self._codec.decode(self._av.Packet(payload))
        except self._av.AVError as e:  # type: ignore[attr-defined]
            raise ProtocolError(f"h264: the access unit did not decode: {e}") from e
        if not pictures:
            return None
        luma = pictures[-1].to_ndarray(format="gray")
        if luma.shape[0] < height or luma.shape[1] < width:
            raise ProtocolError(f"h264: a {luma.shape[1]}x{luma.shape[0]} picture for a "
                                f"{width}x{height} frame")
        return np.ascontiguousarray(luma[:height, :width])


def project(projection: np.ndarray, points: Sequence[float] | np.ndarray) -> np.ndarray:
    """LPS mm points (3 or Nx3) to continuous pixel coordinates (2 or Nx2: column, row; integers
    at pixel centres) with a frame's 3x4 projection."""
    p = np.asarray(points, dtype=np.float64)
    h = np.asarray(projection) @ np.append(p, np.ones(p.shape[:-1] + (1,)), axis=-1).T
    return (h[:2] / h[2]).T


def encode_device_points(seq: int, device_id: str, points: Sequence[Sequence[float]] | np.ndarray
                         ) -> bytes:
    """One device's new points as the binary FLDP message (points travel as float32)."""
    ident = device_id.encode()
    pts = np.asarray(points, dtype="<f4").reshape(-1, 3)
    head = _FLDP.pack(b"FLDP", 1, len(ident), 0, seq, len(pts)) + ident
    return head + b"\0" * (-len(head) % 4) + pts.tobytes()


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


def _dumps(value: Any) -> str:
    """JSON as fluorod reads it: no NaN or infinity (ValueError), numpy values as numbers."""
    return json.dumps(value, allow_nan=False, default=_jsonable, separators=(",", ":"))


def _present(**fields: Any) -> dict[str, Any]:
    return {k: v for k, v in fields.items() if v is not None}


def _tls_context() -> ssl.SSLContext:
    """The system's trust store, or $FLUORO_CA_FILE (a test's own CA), as the C++ client."""
    return ssl.create_default_context(cafile=os.environ.get("FLUORO_CA_FILE") or None)


class Client:
    """fluorod's REST API. url is http://host:port or https://host:port."""

    def __init__(self, url: str, token: str | None = None, timeout_s: float = 30.0) -> None:
        parts = urllib.parse.urlsplit(url)
        if parts.scheme not in ("http", "https") or not parts.netloc:
            raise ValueError(f"url '{url}' must be http://host:port or https://host:port")
        self.url = f"{parts.scheme}://{parts.netloc}"
        self.token = token or None
        self.timeout_s = timeout_s
        handlers: list[urllib.request.BaseHandler] = [urllib.request.ProxyHandler({})]
        if parts.scheme == "https":
            handlers.append(urllib.request.HTTPSHandler(context=_tls_context()))
        self._opener = urllib.request.build_opener(*handlers)

    def request(self, method: str, path: str, body: Any = None
                ) -> tuple[int, dict[str, str], bytes]:
        """One request (body: JSON-able, or None); (status, headers, body bytes). Raises
        FluoroError for a refusal (status 400 and above), OSError when the server is not
        reached."""
        data = None if body is None else _dumps(body).encode()
        req = urllib.request.Request(self.url + path, data=data, method=method)
        if data is not None:
            req.add_header("Content-Type", "application/json")
        if self.token:
            req.add_header("Authorization", f"Bearer {self.token}")
        try:
            with self._opener.open(req, timeout=self.timeout_s) as r:
                return r.status, dict(r.headers.items()), r.read()
        except urllib.error.HTTPError as e:
            raise _refusal(e.code, e.read()) from None

    def _json(self, method: str, path: str, body: Any = None) -> Any:
        _, _, data = self.request(method, path, body)
        return json.loads(data) if data else None

    def health(self) -> dict[str, Any]:
        return self._json("GET", "/healthz")

    def volumes(self) -> list[dict[str, Any]]:
        return self._json("GET", "/v1/volumes")["volumes"]

    def volume(self, volume_id: str) -> dict[str, Any]:
        return self._json("GET", f"/v1/volumes/{urllib.parse.quote(volume_id)}")

    def vessels(self, volume_id: str) -> list[dict[str, Any]]:
        """Each vessel label's axis: {label, name, blood_flow_ml_s, voxels, radius_mm,
        centreline: [[x, y, z], [x, y, z]]} (LPS mm)."""
        return self._json("GET", f"/v1/volumes/{urllib.parse.quote(volume_id)}/vessels")["vessels"]

    def sessions(self) -> list[dict[str, Any]]:
        return self._json("GET", "/v1/sessions")["sessions"]

    def create_session(self, spec: dict[str, Any] | None = None,
                       continues: str | None = None) -> dict[str, Any]:
        """POST /v1/sessions with a session spec (docs/PROTOCOL.md); the new session.
        ``continues``: the record id of a session lost with its node, which this one continues
        when the nodes share a database (a fresh record otherwise)."""
        path = "/v1/sessions"
        if continues:
            path += "?continues=" + urllib.parse.quote(continues, safe="")
        return self._json("POST", path, spec or {})

    def get_session(self, session_id: str) -> dict[str, Any]:
        return self._json("GET", f"/v1/sessions/{urllib.parse.quote(session_id)}")

    def update_session(self, session_id: str, patch: dict[str, Any]) -> dict[str, Any]:
        """PATCH: any subset of a spec; nothing changes when a field is refused."""
        return self._json("PATCH", f"/v1/sessions/{urllib.parse.quote(session_id)}", patch)

    def delete_session(self, session_id: str) -> None:
        self.request("DELETE", f"/v1/sessions/{urllib.parse.quote(session_id)}")

    def runs(self, session_id: str) -> list[dict[str, Any]]:
        """The session's recorded runs (GET /v1/sessions/{id}/runs): run, frames, subtraction,
        dose, whether it is still recording, and its DICOM path."""
        return self._json("GET", f"/v1/sessions/{urllib.parse.quote(session_id)}/runs")["runs"]

    def run_dicom(self, session_id: str, run: int) -> bytes:
        """One run as a DICOM XA multi-frame file's bytes."""
        _, _, data = self.request(
            "GET", f"/v1/sessions/{urllib.parse.quote(session_id)}/runs/{int(run)}")
        return data

    def record(self, record_id: str) -> dict[str, Any]:
        """A session's record, live or ended (GET /v1/records/{id}; the id is the session's):
        its totals, irradiation events, runs, contrast and devices."""
        return self._json("GET", f"/v1/records/{urllib.parse.quote(record_id)}")

    def records(self) -> list[dict[str, Any]]:
        """A line for each record this client may see (GET /v1/records)."""
        return self._json("GET", "/v1/records")["records"]

    def rdsr(self, record_id: str) -> bytes:
        """The record as a DICOM X-Ray Radiation Dose SR file's bytes."""
        _, _, data = self.request("GET", f"/v1/records/{urllib.parse.quote(record_id)}/rdsr")
        return data

    def record_run(self, record_id: str, run: int) -> bytes:
        """A record's run as a DICOM file's bytes: the live session's, or once it ended the
        file fluorod --state-dir kept (FluoroError 503 for the moment it is being written)."""
        _, _, data = self.request(
            "GET", f"/v1/records/{urllib.parse.quote(record_id)}/runs/{int(run)}")
        return data

    def render(self, spec: dict[str, Any] | None = None) -> Render:
        """One image of a session spec, without a session (POST /v1/render)."""
        _, headers, data = self.request("POST", "/v1/render", spec or {})
        h = {k.lower(): v for k, v in headers.items()}
        fmt, width, height = (h["x-fluoro-format"], int(h["x-fluoro-width"]),
                              int(h["x-fluoro-height"]))
        projection = np.array([float(v) for v in h["x-fluoro-projection"].split(",")]).reshape(3, 4)
        image = (H264Decoder().decode(data, width, height) if fmt == "h264"
                 else decode_image(fmt, width, height, data))
        return Render(fmt, width, height, float(h["x-fluoro-render-ms"]), projection, data, image)


def _refusal(status: int, body: bytes) -> FluoroError:
    """The error body every refusal carries: {"error": {"code", "field", "message"}}."""
    try:
        e = json.loads(body)["error"]
        return FluoroError(status, str(e.get("code", "")), str(e.get("field", "")),
                           str(e.get("message", "")))
    except (ValueError, KeyError, TypeError, AttributeError):
        return FluoroError(status, "", "", body.decode("utf-8", "replace"))


# A spec's fields that are objects: a control's fields merge into them, field by field.
_NESTED = ("pose", "detector", "beam", "effects")


def _merge(spec: dict[str, Any], patch: dict[str, Any]) -> None:
    for key, value in patch.items():
        spec[key] = {**spec.get(key, {}), **value} if key in _NESTED else value


def _spec_patch(kind: str, fields: dict[str, Any]) -> Callable[[dict[str, Any]], None] | None:
    """How an accepted control changes the spec a recreated session starts from (None: an
    action, which changes none: inject, mask)."""
    if kind in _NESTED:
        patch = {kind: fields}
    elif kind in ("pedal", "record", "frame_rate", "format", "subtraction", "devices"):
        key, spec_key = {"pedal": ("on", "pedal"), "record": ("on", "record"),
                         "frame_rate": ("fps", "fps"),
                         "format": ("format", "format"), "subtraction": ("mode", "subtraction"),
                         "devices": ("devices", "devices")}[kind]
        if key not in fields:
            return None  # refused by the server: missing
        patch = {spec_key: fields[key]}
    elif kind == "device_points":
        return lambda spec: _move_device(spec, fields.get("id"), fields.get("points"))
    else:
        return None
    return lambda spec: _merge(spec, patch)


def _move_device(spec: dict[str, Any], device_id: Any, points: Any) -> None:
    for device in spec.get("devices", []):
        if device.get("id") == device_id:
            device["points"] = points


class Session:
    """A session's WebSocket: controls out, frames and events in.

    Creates the session from spec (or attaches to session_id) and opens its socket; raises
    FluoroError when the server refuses either. Frames and events wait in bounded queues
    (max_frames, max_events: the oldest make room) until taken with next_frame, wait_frame,
    latest_frame, next_event or wait_event. token_in_query sends the token as ?token= (as a
    browser must) instead of an Authorization header."""

    def __init__(self, client: Client, spec: dict[str, Any] | None = None, *,
                 session_id: str | None = None, recreate: bool = False, give_up_s: float = 15.0,
                 token_in_query: bool = False, max_frames: int = 16,
                 max_events: int = 4096) -> None:
        if spec is not None and session_id is not None:
            raise ValueError("give a spec to create a session, or the id of one, not both")
        self.client = client
        self.recreate = recreate
        self.give_up_s = give_up_s
        self.token_in_query = token_in_query
        # The settings a recreated session starts from: the spec, then every accepted control.
        self._spec: dict[str, Any] = json.loads(_dumps(spec or {}))
        self._cond = threading.Condition()
        self._frames: collections.deque[Frame] = collections.deque(maxlen=max_frames)
        self._events: collections.deque[dict[str, Any]] = collections.deque(maxlen=max_events)
        self._next_seq = 1
        self._sent: dict[int, float] = {}  # seq -> send time, until a frame reflects it
        self._last_reflected = 0
        # Settings sent and not yet answered: seq -> their change to _spec, in seq order (see
        # _settle).
        self._pending: dict[int, Callable[[dict[str, Any]], None]] = {}
        # Set under _cond, so that a send() or a recreate's new session is either before it or
        # sees it.
        self._closing = threading.Event()
        self._ended: str | None = None  # why the stream ended, once it has
        self._open = False  # the socket (set on the loop thread)
        self._video: H264Decoder | None = None  # h264 (on the loop thread)
        self.created: dict[str, Any] | None = None  # the server's reply when this created it
        if session_id is None:
            self.created = client.create_session(self._spec)
            session_id = self.created["id"]
        self._id: str = session_id
        self._loop = asyncio.new_event_loop()
        self._outgoing: asyncio.Queue[str | bytes] = asyncio.Queue()
        self._thread = threading.Thread(target=self._loop.run_forever, daemon=True,
                                        name=f"fluoro-{session_id}")
        self._thread.start()
        self._ws: websockets.WebSocketClientProtocol  # set on the loop thread
        try:
            self._task = asyncio.run_coroutine_threadsafe(self._start(), self._loop).result()
        except BaseException:
            self._stop_loop()
            if self.created is not None:  # made for this stream alone: else left to the reaper
                with contextlib.suppress(OSError, FluoroError):
                    client.delete_session(session_id)
            raise

    # ---- state ----
    @property
    def id(self) -> str:
        """The session's id; a new one once recreated."""
        with self._cond:
            return self._id

    @property
    def connected(self) -> bool:
        """The socket is open (False while a lost session is being recreated)."""
        return self._open

    @property
    def closed_reason(self) -> str | None:
        """Why the stream ended (None while it runs)."""
        return self._ended

    def info(self) -> dict[str, Any]:
        """The session as GET /v1/sessions/{id} describes it."""
        return self.client.get_session(self.id)

    def update(self, patch: dict[str, Any]) -> dict[str, Any]:
        """PATCH the session (a recreated one keeps the change too)."""
        reply = self.client.update_session(self.id, patch)
        with self._cond:
            _merge(self._spec, json.loads(_dumps(patch)))
        return reply

    def remove(self) -> None:
        """DELETE the session (close() first, or a recreating client brings it back)."""
        self.client.delete_session(self.id)

    # ---- controls ----
    def send(self, kind: str, **fields: Any) -> int:
        """A control message {"type": kind, "seq": next, **fields}; returns its seq."""
        if "type" in fields or "seq" in fields:
            raise TypeError("send() gives the type and the seq itself")
        with self._cond:
            self._check_open()
            seq = self._next_seq
            text = _dumps({"type": kind, "seq": seq, **fields})  # ValueError: nothing sent
            self._next_seq += 1
            self._remember(seq, _spec_patch(kind, json.loads(_dumps(fields))))
            self._enqueue(text)
        return seq

    def pose(self, primary_deg: float | None = None, secondary_deg: float | None = None,
             sid_mm: float | None = None, sod_mm: float | None = None,
             table_mm: Sequence[float] | None = None) -> int:
        """The C-arm: absent fields keep their value. table_mm is LPS [x, y, z]."""
        return self.send("pose", **_present(primary_deg=primary_deg, secondary_deg=secondary_deg,
                                            sid_mm=sid_mm, sod_mm=sod_mm, table_mm=table_mm))

    def detector(self, width_mm: float | None = None, height_mm: float | None = None,
                 cols: int | None = None, rows: int | None = None) -> int:
        return self.send("detector", **_present(width_mm=width_mm, height_mm=height_mm,
                                                cols=cols, rows=rows))

    def pedal(self, on: bool) -> int:
        return self.send("pedal", on=on)

    def record(self, on: bool) -> int:
        """Recording on: each pedal-down sequence becomes a run (Client.runs)."""
        return self.send("record", on=on)

    def inject(self, *, rate_ml_s: float, duration_s: float, label: int | None = None,
               tip_mm: Sequence[float] | None = None, device: str | None = None,
               concentration_mg_ml: float | None = None,
               blood_flow_ml_s: float | None = None) -> int:
        """Contrast: at tip_mm (LPS), through a catheter (device) and/or into label's vessel."""
        return self.send("inject", **_present(
            label=label, tip_mm=tip_mm, device=device, rate_ml_s=rate_ml_s,
            duration_s=duration_s, concentration_mg_ml=concentration_mg_ml,
            blood_flow_ml_s=blood_flow_ml_s))

    def beam(self, kvp: float | None = None, ma: float | None = None,
             pulse_ms: float | None = None, al_mm: float | None = None,
             cu_mm: float | None = None, polychromatic: bool | None = None,
             abc: bool | None = None) -> int:
        return self.send("beam", **_present(kvp=kvp, ma=ma, pulse_ms=pulse_ms, al_mm=al_mm,
                                            cu_mm=cu_mm, polychromatic=polychromatic, abc=abc))

    def effects(self, noise: bool | None = None, blur_px: float | None = None,
                scatter_spr: float | None = None, scatter: bool | None = None,
                grid: bool | None = None, collimation: Sequence[float] | None = None,
                temporal_filter: float | None = None) -> int:
        """temporal_filter: recursive filtering's weight in [0, 0.95] (0: off)."""
        return self.send("effects", **_present(noise=noise, blur_px=blur_px,
                                               scatter_spr=scatter_spr, scatter=scatter,
                                               grid=grid, collimation=collimation,
                                               temporal_filter=temporal_filter))

    def subtraction(self, mode: str) -> int:
        """off, dsa or roadmap."""
        return self.send("subtraction", mode=mode)

    def mask(self) -> int:
        """A new subtraction mask from the next frame."""
        return self.send("mask")

    def frame_rate(self, fps: float) -> int:
        return self.send("frame_rate", fps=fps)

    def format(self, fmt: str) -> int:
        """jpeg, png16, raw16 or float32."""
        return self.send("format", format=fmt)

    def devices(self, devices: Iterable[dict[str, Any]]) -> int:
        """The whole device set (docs/PROTOCOL.md, "Devices"), replacing the last; [] removes
        every device."""
        return self.send("devices", devices=list(devices))

    def device_points(self, device_id: str,
                      points: Sequence[Sequence[float]] | np.ndarray, binary: bool = True) -> int:
        """One device's new points (LPS mm, the last is the tip): as a binary FLDP message
        (float32, the cheap form), or as JSON device_points (binary=False)."""
        if not binary:
            return self.send("device_points", id=device_id, points=points)
        with self._cond:
            self._check_open()
            seq = self._next_seq
            message = encode_device_points(seq, device_id, points)
            self._next_seq += 1
            self._remember(seq, _spec_patch("device_points", {
                "id": device_id, "points": np.asarray(points, dtype=np.float64).tolist()}))
            self._enqueue(message)
        return seq

    def send_text(self, raw: str) -> None:
        """A raw text message, unvalidated, no seq assigned (for tests)."""
        self._send_raw(raw)

    def send_binary(self, raw: bytes) -> None:
        """A raw binary message, unvalidated (for tests)."""
        self._send_raw(bytes(raw))

    def _send_raw(self, message: str | bytes) -> None:
        with self._cond:
            self._check_open()
            self._enqueue(message)

    def _check_open(self) -> None:
        if self._closing.is_set() or self._ended is not None:
            raise SessionClosed(self._ended or "closed")

    def _enqueue(self, message: str | bytes) -> None:
        """Hands a message to the loop thread. Under _cond, after _check_open: close() sets
        _closing under _cond before it stops the loop, so the loop is still open here."""
        self._loop.call_soon_threadsafe(self._outgoing.put_nowait, message)

    def _remember(self, seq: int, patch: Callable[[dict[str, Any]], None] | None) -> None:
        self._sent[seq] = time.monotonic()
        # Controls no frame reflects (pedal off, a paused stream) are forgotten.
        while len(self._sent) > 4096:
            del self._sent[next(iter(self._sent))]
        if patch is not None:  # a setting (actions change nothing a recreation starts from)
            self._pending[seq] = patch

    def _settle(self, seq: int, applied: bool) -> None:
        """An ack (applied) or error event for seq, under _cond. The server handles controls in
        order but does not answer every one: it drops those over --max-controls-per-s unparsed,
        and a slow reader loses old events. So an answer to seq settles every earlier setting
        as applied (the client meant it), in seq order, before seq's own (an error drops it: a
        refused setting would make every recreation fail). That keeps _pending bounded, and an
        older setting can never undo a newer one."""
        for earlier in [s for s in self._pending if s < seq]:  # dict order is seq order
            self._pending.pop(earlier)(self._spec)
        patch = self._pending.pop(seq, None)
        if patch is not None and applied:
            patch(self._spec)

    # ---- frames and events ----
    def next_frame(self, timeout_s: float = 10.0) -> Frame:
        """The oldest frame not yet taken."""
        return self._take(self._frames, lambda f: True, timeout_s, discard=True)

    def wait_frame(self, min_seq: int = 0, timeout_s: float = 10.0) -> Frame:
        """The first frame whose last_seq is min_seq or later; older frames are discarded."""
        return self._take(self._frames, lambda f: f.header.last_seq >= min_seq, timeout_s,
                          discard=True)

    def latest_frame(self, timeout_s: float = 10.0) -> Frame:
        """The newest frame (waiting for one when none is queued); the older are discarded."""
        with self._cond:
            if self._frames:
                frame = self._frames[-1]
                self._frames.clear()
                return frame
        return self.next_frame(timeout_s)

    def next_event(self, timeout_s: float = 10.0) -> dict[str, Any]:
        """The oldest event not yet taken."""
        return self._take(self._events, lambda e: True, timeout_s, discard=False)

    def wait_event(self, kind: str | None = None, *, seq: int | None = None,
                   where: Callable[[dict[str, Any]], bool] | None = None,
                   timeout_s: float = 10.0) -> dict[str, Any]:
        """The oldest event of type kind (any when None), with that seq, for which where()
        holds; the events before it stay queued."""
        def match(e: dict[str, Any]) -> bool:
            return ((kind is None or e.get("type") == kind) and (seq is None or e.get("seq") == seq)
                    and (where is None or where(e)))
        return self._take(self._events, match, timeout_s, discard=False)

    def drain_events(self) -> list[dict[str, Any]]:
        """Every queued event, oldest first."""
        with self._cond:
            events = list(self._events)
            self._events.clear()
            return events

    def _take(self, queue: collections.deque[Any], match: Callable[[Any], bool],
              timeout_s: float, discard: bool) -> Any:
        """Removes and returns the first item of queue that matches, waiting up to timeout_s.
        discard: the items before it go too. Raises TimeoutError, or SessionClosed once the
        stream has ended and nothing queued matches."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                for k, item in enumerate(queue):
                    if match(item):
                        if discard:
                            for _ in range(k + 1):
                                queue.popleft()
                        else:
                            del queue[k]
                        return item
                if self._ended is not None:
                    raise SessionClosed(self._ended)
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"session {self._id}: nothing matched in {timeout_s} s")
                self._cond.wait(left)

    # ---- closing ----
    def close(self) -> None:
        """Closes the socket (a close handshake) and ends the client's thread. The session
        (the one id names, a recreated one too) stays until deleted or reaped
        (--session-idle-s)."""
        with self._cond:
            if self._closing.is_set():
                return
            self._closing.set()
        try:
            asyncio.run_coroutine_threadsafe(self._shutdown(), self._loop).result(10)
        finally:
            self._stop_loop()
            with self._cond:
                if self._ended is None:
                    self._ended = "closed"
                self._cond.notify_all()

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _stop_loop(self) -> None:
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join()
        self._loop.close()

    # ---- the loop thread ----
    async def _start(self) -> asyncio.Task[None]:
        """Opens the socket, then runs the stream in a task (_shutdown ends it)."""
        self._ws = await self._connect()
        return asyncio.create_task(self._run())

    async def _shutdown(self) -> None:
        """close()'s part: the close handshake, then _run cancelled and awaited here, so that it
        has ended before the loop stops (it may be recreating: sleeping, connecting, or waiting
        for a create, which finishes in its thread, see _create_again)."""
        await self._ws.close()
        self._task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await self._task

    async def _connect(self) -> websockets.WebSocketClientProtocol:
        scheme = "wss" if self.client.url.startswith("https") else "ws"
        url = f"{scheme}{self.client.url[self.client.url.index(':'):]}/v1/sessions/{self.id}/ws"
        headers = {}
        if self.client.token and self.token_in_query:
            url += "?token=" + urllib.parse.quote(self.client.token, safe="")
        elif self.client.token:
            headers["Authorization"] = f"Bearer {self.client.token}"
        try:
            ws = await websockets.connect(
                url, extra_headers=headers, max_size=256 << 20, compression=None,
                open_timeout=10, close_timeout=1, ssl=_tls_context() if scheme == "wss" else None)
        except websockets.exceptions.InvalidStatusCode as e:
            raise FluoroError(e.status_code, "", "",
                              f"the WebSocket of session {self.id} was refused") from None
        self._open = True
        return ws

    async def _run(self) -> None:
        reason = await self._pump(self._ws)
        while self.recreate and not self._closing.is_set():
            failure = await self._recreate(reason)
            if failure is not None:
                reason = failure
                break
            reason = await self._pump(self._ws)
        with self._cond:
            self._ended = reason
            self._cond.notify_all()

    async def _pump(self, ws: websockets.WebSocketClientProtocol) -> str:
        """Reads the socket until it ends, writing the outgoing queue meanwhile; why it ended."""
        writer = asyncio.create_task(self._write(ws))
        try:
            async for message in ws:
                self._receive(message)
            return "closed" if self._closing.is_set() else f"closed by the server ({ws.close_code})"
        except websockets.exceptions.ConnectionClosed as e:
            return f"connection lost ({e})"
        except ProtocolError as e:
            await ws.close()
            return f"bad frame: {e}"
        finally:
            self._open = False
            writer.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await writer

    async def _write(self, ws: websockets.WebSocketClientProtocol) -> None:
        with contextlib.suppress(websockets.exceptions.ConnectionClosed):
            while True:
                await ws.send(await self._outgoing.get())

    async def _recreate(self, why: str) -> str | None:
        """Creates the session again from the settings last sent and reopens the socket:
        None once it has, or why it gave up."""
        old = self.id
        with self._cond:
            # What the lost session had not answered may have been applied: keep it, in seq
            # order, on top of what it had.
            for patch in self._pending.values():
                patch(self._spec)
            self._pending.clear()
            spec = copy.deepcopy(self._spec)
        while not self._outgoing.empty():  # meant for the lost session
            self._outgoing.get_nowait()
        until = time.monotonic() + self.give_up_s
        last_error = "closed"
        while not self._closing.is_set() and time.monotonic() < until:
            await asyncio.sleep(0.2)
            try:
                if not await asyncio.to_thread(self._create_again, spec):
                    return "closed"
                self._ws = await self._connect()
            except (OSError, FluoroError, asyncio.TimeoutError,
                    websockets.exceptions.WebSocketException) as e:
                last_error = str(e)
                continue
            if self._closing.is_set():  # close() came while it was being recreated
                await self._ws.close()
                return "closed"
            message = f"session {old} was lost ({why}); recreated as {self._id}"
            self._push_event({"type": "recreated", "message": message, "id": self._id,
                              "was": old})
            return None
        return f"{why}; recreating it failed: {last_error}"

    def _create_again(self, spec: dict[str, Any]) -> bool:
        """On a worker thread: creates the session from spec and makes it this client's (True),
        unless close() has begun (False): then nothing would use it, and it is deleted. It runs
        to its end even when close() cancels the recreate that awaits it."""
        record = (self.created or {}).get("record_id") or self._id
        created = self.client.create_session(spec, continues=record)
        with self._cond:
            if not self._closing.is_set():
                self._id = created["id"]
                self.created = created
                return True
        with contextlib.suppress(OSError, FluoroError):
            self.client.delete_session(created["id"])
        return False

    def _receive(self, message: str | bytes) -> None:
        now = time.monotonic()
        if isinstance(message, str):
            try:
                event = json.loads(message)
            except ValueError:
                return  # not an event: ignored, the stream goes on
            if isinstance(event, dict) and isinstance(event.get("type"), str):
                self._push_event(event)
            return
        header, payload = decode_frame(message)
        image: np.ndarray | bytes | None
        if header.format == "h264":
            if header.key:  # a stream starts (again) here: a new socket, a lost frame
                self._video = H264Decoder()
            image = (self._video.decode(payload, header.width, header.height)
                     if self._video is not None else None)
        else:
            image = decode_image(header.format, header.width, header.height, payload)
        latency_ms = None
        with self._cond:
            if header.last_seq > self._last_reflected:
                self._last_reflected = header.last_seq
                sent = self._sent.get(header.last_seq)
                if sent is not None:
                    latency_ms = (now - sent) * 1e3
                for seq in [s for s in self._sent if s <= header.last_seq]:
                    del self._sent[seq]
            self._frames.append(Frame(header, payload, image, now, latency_ms))
            self._cond.notify_all()

    def _push_event(self, event: dict[str, Any]) -> None:
        with self._cond:
            seq = event.get("seq")
            # send_text and send_binary may carry seqs this client never gave: those settle
            # nothing.
            if event["type"] in ("ack", "error") and isinstance(seq, int) and seq < self._next_seq:
                self._settle(seq, applied=event["type"] == "ack")
            self._events.append(event)
            self._cond.notify_all()
