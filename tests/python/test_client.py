"""The Python client (client-demo/python) against a real fluorod on loopback.

    /usr/bin/python3 tests/python/test_client.py FLUOROD_PATH [unittest options]

Needs websockets (10.4, Debian's python3-websockets) and numpy. One daemon serves the tests
(a 64x64x60 phantom, small frames), a second the rate limit's; each is stopped with SIGTERM at
the end and must exit 0.
"""

from __future__ import annotations

import atexit
import contextlib
import csv
import gc
import math
import os
import pathlib
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
import unittest
import weakref
from typing import Any, NoReturn

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]
DEMO = ROOT / "client-demo" / "python"
sys.path.insert(0, str(DEMO))

from fluoro_client import (  # noqa: E402
    Client, FluoroError, Session, SessionClosed, encode_device_points, project)

FLUOROD = os.environ.get("FLUOROD", "")
AORTA = 3  # the phantom's descending aorta
DAEMON_ARGS = ["--phantom-dims", "64x64x60", "--log-level", "warn", "--session-idle-s", "20",
               "--fps", "20"]

# 64 x 48 pixels of 12.5 mm: the field at the isocentre (545 x 409 mm) is wider than the
# phantom's box (358 x 358 x 330 mm), so the corner pixels see only air.
WIDE = {"detector": {"width_mm": 800, "height_mm": 600, "cols": 64, "rows": 48},
        "format": "float32", "fps": 20}


class Daemon:
    """fluorod on an ephemeral loopback port (as tests/support/daemon.h starts it)."""

    def __init__(self, path: str, args: list[str]) -> None:
        self.dir = tempfile.TemporaryDirectory(prefix="fluoro-pytest-")
        d = pathlib.Path(self.dir.name)
        (d / "data").mkdir()
        port_file = d / "port"
        self.log_path = d / "fluorod.log"
        with open(self.log_path, "wb") as log:
            self.proc = subprocess.Popen(
                [path, "--port", "0", "--port-file", str(port_file), "--data-root",
                 str(d / "data"), *args], stdout=subprocess.DEVNULL, stderr=log)
        deadline = time.monotonic() + 30
        while not (port_file.exists() and port_file.read_text().strip()):
            if self.proc.poll() is not None:
                raise RuntimeError(f"fluorod exited at start:\n{self.log()}")
            if time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"fluorod did not start:\n{self.log()}")
            time.sleep(0.05)
        self.url = f"http://127.0.0.1:{int(port_file.read_text())}"

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def stop(self) -> int:
        """SIGTERM, then the exit status (killed after 20 s: -9)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode


daemon: Daemon | None = None


def setUpModule() -> None:
    global daemon
    daemon = start(DAEMON_ARGS)


def tearDownModule() -> None:
    if daemon is not None:
        stop(daemon)


def start(args: list[str]) -> Daemon:
    if not FLUOROD or not os.access(FLUOROD, os.X_OK):
        raise RuntimeError(f"no fluorod at '{FLUOROD}': pass its path as the first argument")
    d = Daemon(FLUOROD, args)
    atexit.register(d.stop)  # an interrupted run too
    return d


def stop(d: Daemon) -> None:
    code = d.stop()
    d.dir.cleanup()
    if code != 0:
        raise RuntimeError(f"fluorod exited with {code} on SIGTERM")


class GatedClient(Client):
    """A Client whose create_session, once armed, waits for release (a recreate caught in the
    middle of its create), and which records the sessions it creates and deletes."""

    def __init__(self, url: str) -> None:
        super().__init__(url)
        self.armed = False
        self.entered = threading.Event()
        self.release = threading.Event()
        self.created_ids: list[str] = []
        self.deleted_ids: list[str] = []
        self.deleted = threading.Event()

    def create_session(self, spec: dict[str, Any] | None = None,
                       continues: str | None = None) -> dict[str, Any]:
        if self.armed:
            self.entered.set()
            self.release.wait(10)
        created = super().create_session(spec, continues)
        self.created_ids.append(created["id"])
        return created

    def delete_session(self, session_id: str) -> None:
        super().delete_session(session_id)
        self.deleted_ids.append(session_id)
        self.deleted.set()


class NoSocketSession(Session):
    """A Session whose WebSocket is always refused."""

    async def _connect(self) -> NoReturn:
        raise FluoroError(503, "busy", "", "refused by the test")


class SessionTest(unittest.TestCase):
    """A client of the module's daemon (daemon_url) and the sessions a test opens, each closed
    and deleted after it. No tests of its own: test_runs.py builds on it too."""

    def daemon_url(self) -> str:
        assert daemon is not None
        return daemon.url

    def setUp(self) -> None:
        self.client = Client(self.daemon_url())
        self.sessions: list[Session] = []

    def tearDown(self) -> None:
        for s in self.sessions:
            s.close()
            try:
                self.client.delete_session(s.id)
            except FluoroError as e:
                self.assertEqual(e.status, 404)  # the test deleted it already

    def open(self, spec: dict[str, Any], client: Client | None = None,
             **options: Any) -> Session:
        s = Session(client or self.client, spec, **options)
        self.sessions.append(s)
        return s


class ClientTest(SessionTest):
    def test_volumes_and_the_session_json(self) -> None:
        phantom = next(v for v in self.client.volumes() if v["id"] == "phantom")
        self.assertEqual(phantom["dims"], [64, 64, 60])
        self.assertIn(AORTA, phantom["labels"])
        self.assertEqual(self.client.health()["status"], "ok")

        created = self.client.create_session({**WIDE, "pose": {"primary_deg": 12.5}})
        sid = created["id"]
        try:
            self.assertRegex(sid, r"^s[0-9a-f]{32}$")
            self.assertEqual(created["volume"], "phantom")
            self.assertEqual(created["detector"]["cols"], 64)
            self.assertEqual(created["detector"]["rows"], 48)
            self.assertEqual(created["format"], "float32")
            self.assertEqual(created["pose"]["primary_deg"], 12.5)
            self.assertEqual(created["last_seq"], 0)
            self.assertIn(sid, [s["id"] for s in self.client.sessions()])
            patched = self.client.update_session(sid, {"fps": 7, "pose": {"secondary_deg": -5}})
            self.assertEqual(patched["fps"], 7)
            self.assertEqual(patched["pose"]["secondary_deg"], -5)
            self.assertEqual(patched["pose"]["primary_deg"], 12.5)
            self.assertEqual(self.client.get_session(sid)["fps"], 7)
        finally:
            self.client.delete_session(sid)
        with self.assertRaises(FluoroError) as e:
            self.client.get_session(sid)
        self.assertEqual((e.exception.status, e.exception.code), (404, "not_found"))

    def test_frames_are_line_integrals_of_the_phantom(self) -> None:
        s = self.open(WIDE)
        self.assertEqual(s.wait_event("state")["session"]["id"], s.id)
        f = s.next_frame()
        h = f.header
        self.assertEqual((h.format, h.width, h.height, h.version), ("float32", 64, 48, 1))
        self.assertEqual(h.payload_bytes, 64 * 48 * 4)
        self.assertEqual(f.image.dtype, np.float32)
        self.assertEqual(f.image.shape, (48, 64))
        p = f.image
        self.assertTrue(np.isfinite(p).all())
        self.assertGreaterEqual(float(p.min()), 0.0)
        centre = float(p[20:28, 28:36].mean())
        corners = [float(p[0, 0]), float(p[0, -1]), float(p[-1, 0]), float(p[-1, -1])]
        print(f"\nAP line integrals: centre {centre:.3f}, corners {corners}, max {p.max():.3f}")
        self.assertLess(max(corners), 1e-3, "the corners see air")
        self.assertGreater(centre, 1.0, "the thorax attenuates")

        # The volume box's centre (the isocentre) lands on the image centre.
        v = self.client.volume("phantom")
        box_centre = (np.array(v["origin_mm"])
                      + np.array(v["spacing_mm"]) * (np.array(v["dims"]) - 1) / 2)
        px = project(h.projection, box_centre)
        np.testing.assert_allclose(px, [(64 - 1) / 2, (48 - 1) / 2], atol=0.05)
        self.assertEqual(h.projection.shape, (3, 4))

    def test_h264_frames_decode_to_the_raw16_image(self) -> None:
        """h264 (PyAV): the first frame an IDR, each frame a uint8 picture, the last one the
        raw16 image of the same spec to a grey level; POST /v1/render answers one IDR."""
        spec = {**WIDE, "format": "h264", "adaptive": False, "pose": {"primary_deg": 15}}
        s = self.open(spec)
        first = s.next_frame()
        self.assertTrue(first.header.key)
        self.assertEqual(first.header.format, "h264")
        frames = [first] + [s.next_frame() for _ in range(8)]
        for f in frames:
            self.assertIsInstance(f.image, np.ndarray)
            self.assertEqual((f.image.dtype, f.image.shape), (np.uint8, (48, 64)))
        raw = self.client.render({**spec, "format": "raw16"}).image
        diff = np.abs(frames[-1].image.astype(float) - raw.astype(float) / 257)
        print(f"\nh264 against raw16: mean {diff.mean():.3f}, worst {diff.max():.1f} grey levels")
        self.assertLess(float(diff.mean()), 1.0)
        one = self.client.render(spec)
        self.assertEqual((one.format, one.image.shape), ("h264", (48, 64)))
        self.assertLess(float(np.abs(one.image.astype(float) - raw / 257).mean()), 2.0)

    def test_a_pose_change_is_reflected(self) -> None:
        s = self.open(WIDE)
        before = s.next_frame()
        self.assertEqual(before.header.last_seq, 0)
        seq = s.pose(primary_deg=30, secondary_deg=10)
        self.assertEqual(s.wait_event("ack", seq=seq)["applied"], "pose")
        after = s.wait_frame(min_seq=seq)
        self.assertEqual(after.header.last_seq, seq)
        self.assertIsNotNone(after.latency_ms)
        self.assertTrue(0 < after.latency_ms < 5000, after.latency_ms)
        self.assertGreater(after.header.frame, before.header.frame)
        self.assertGreater(float(np.abs(after.image - before.image).max()), 0.1)
        self.assertFalse(np.allclose(after.header.projection, before.header.projection))
        info = s.info()
        self.assertEqual(info["pose"]["primary_deg"], 30)
        self.assertGreaterEqual(info["last_seq"], seq)
        print(f"\npose-to-frame latency {after.latency_ms:.1f} ms")

    def test_an_injection_is_echoed(self) -> None:
        s = self.open(WIDE)
        s.next_frame()
        seq = s.inject(label=AORTA, rate_ml_s=4, duration_s=2)
        self.assertEqual(s.wait_event("ack", seq=seq)["applied"], "inject")
        e = s.wait_event("injection", seq=seq)
        self.assertEqual(e["vessel_label"], AORTA)
        self.assertTrue(e["rendered"])
        self.assertEqual(len(e["tip_mm"]), 3)
        self.assertGreater(e["peak_mg_ml"], 0)
        self.assertGreaterEqual(e["t_s"], 0)

    def test_invalid_controls_name_the_field(self) -> None:
        s = self.open(WIDE)
        s.next_frame()
        seq = s.pose(primary_deg=500)
        e = s.wait_event("error", seq=seq)
        self.assertEqual((e["code"], e["field"]), ("bad_request", "primary_deg"))
        seq = s.send("pose", primary_deg=1, bogus=2)
        self.assertEqual(s.wait_event("error", seq=seq)["field"], "bogus")
        seq = s.send("warp", speed=9)
        self.assertEqual(s.wait_event("error", seq=seq)["field"], "type")
        # NaN is not JSON: the client refuses to send it; the server, raw, as malformed.
        with self.assertRaises(ValueError):
            s.pose(primary_deg=math.nan)
        s.send_text('{"type":"pose","seq":900,"primary_deg":NaN}')
        e = s.wait_event("error")  # malformed: no seq to name
        self.assertEqual((e["code"], e["field"]), ("bad_request", ""))
        # FLDP: a device that is not there is refused, naming id and echoing the header's seq.
        s.send_binary(encode_device_points(901, "nowhere", [[0, 0, 0], [0, 0, 10]]))
        e = s.wait_event("error", seq=901)
        self.assertEqual(e["field"], "id")
        # The stream goes on.
        seq = s.pose(primary_deg=-15)
        self.assertEqual(s.wait_frame(min_seq=seq).header.last_seq, seq)

    def test_devices_and_binary_point_updates(self) -> None:
        s = self.open(WIDE)
        wire = {"id": "wire", "kind": "guidewire", "diameter_mm": 0.89,
                "points": [[0, 0, -60], [0, 0, -20]]}
        seq = s.devices([wire])
        self.assertEqual(s.wait_event("ack", seq=seq)["applied"], "devices")
        tip = [10.0, 5.0, 20.0]
        seq = s.device_points("wire", np.array([[0, 0, -60], [0, 0, -20], tip]))
        self.assertEqual(s.wait_event("ack", seq=seq)["applied"], "device_points")
        f = s.wait_frame(min_seq=seq)
        tips = s.wait_event("tips", where=lambda e: e["frame"] == f.header.frame)
        self.assertEqual(tips["seq"], f.header.last_seq)
        self.assertEqual(tips["tips"][0]["id"], "wire")
        np.testing.assert_allclose(tips["tips"][0]["px"], project(f.header.projection, tip),
                                   atol=0.01)
        self.assertEqual(s.info()["devices"][0]["points"][-1], tip)
        seq = s.device_points("wire", [[0, 0, -60], [0, 0, -30]], binary=False)
        self.assertEqual(s.wait_event("ack", seq=seq)["applied"], "device_points")

    def test_http_refusals_raise_fluoro_error(self) -> None:
        with self.assertRaises(FluoroError) as e:
            self.client.create_session({"volume": "nope"})
        self.assertEqual((e.exception.status, e.exception.code, e.exception.field),
                         (404, "not_found", "volume"))
        with self.assertRaises(FluoroError) as e:
            Session(self.client, {"fps": 500})
        self.assertEqual((e.exception.status, e.exception.code, e.exception.field),
                         (400, "bad_request", "fps"))
        with self.assertRaises(FluoroError) as e:
            Session(self.client, session_id="s" + "0" * 32)  # no such session: 404 upgrade
        self.assertEqual(e.exception.status, 404)

    def test_a_one_shot_render(self) -> None:
        r = self.client.render({**WIDE, "pose": {"primary_deg": 90}})
        self.assertEqual((r.format, r.width, r.height), ("float32", 64, 48))
        self.assertEqual(r.image.shape, (48, 64))
        self.assertGreater(float(r.image.max()), 1.0)
        self.assertEqual(r.projection.shape, (3, 4))
        raw = self.client.render({**WIDE, "format": "raw16"})
        self.assertEqual((raw.image.dtype, raw.image.shape), (np.uint16, (48, 64)))
        self.assertGreater(int(raw.image.max()), int(raw.image.min()))

    def test_a_lost_session_is_recreated(self) -> None:
        s = self.open(WIDE, recreate=True, give_up_s=10)
        s.next_frame()
        s.beam(kvp=70)
        s.pose(primary_deg=500)  # refused: not part of the recreated session
        seq = s.pose(primary_deg=25)
        s.wait_event("ack", seq=seq)
        old = s.id
        self.client.delete_session(old)
        e = s.wait_event("recreated", timeout_s=15)
        self.assertEqual(e["was"], old)
        self.assertEqual(e["id"], s.id)
        self.assertNotEqual(s.id, old)
        info = s.info()
        self.assertEqual(info["pose"]["primary_deg"], 25)
        self.assertEqual(info["beam"]["kvp"], 70)
        self.assertEqual(info["detector"]["rows"], 48)
        seq = s.pose(primary_deg=26)
        f = s.wait_frame(min_seq=seq)
        self.assertEqual(f.header.last_seq, seq)
        self.assertTrue(s.connected)
        with self.assertRaises(FluoroError) as gone:
            self.client.get_session(old)
        self.assertEqual(gone.exception.status, 404)

    def test_a_lost_session_without_recreate_ends_the_stream(self) -> None:
        s = self.open(WIDE)
        s.next_frame()
        self.client.delete_session(s.id)
        self.assertIn("deleted", s.wait_event("closing")["message"])
        with self.assertRaises(SessionClosed):
            while True:
                s.next_frame(timeout_s=5)
        with self.assertRaises(SessionClosed):
            s.pose(primary_deg=1)

    def test_a_failed_socket_deletes_the_session_it_created(self) -> None:
        before = {x["id"] for x in self.client.sessions()}
        with self.assertRaises(FluoroError):
            NoSocketSession(self.client, WIDE)
        self.assertEqual({x["id"] for x in self.client.sessions()} - before, set())
        # A session it attached to is not its own: it stays.
        sid = self.client.create_session(WIDE)["id"]
        try:
            with self.assertRaises(FluoroError):
                NoSocketSession(self.client, session_id=sid)
            self.assertEqual(self.client.get_session(sid)["id"], sid)
        finally:
            self.client.delete_session(sid)

    def test_close_during_a_recreate(self) -> None:
        client = GatedClient(self.client.url)
        self.addCleanup(client.release.set)
        s = Session(client, WIDE, recreate=True, give_up_s=10)
        try:
            s.next_frame()
            old = s.id
            client.armed = True
            self.client.delete_session(old)
            self.assertTrue(client.entered.wait(10), "the recreate did not begin")
        finally:
            s.close()  # while its create_session waits
        self.assertEqual((s.closed_reason, s.id), ("closed", old))
        client.release.set()
        # The create finishes after close() began: nothing would use that session.
        self.assertTrue(client.deleted.wait(10), "the late session was not deleted")
        late = client.created_ids[-1]
        self.assertNotEqual(late, old)
        self.assertEqual(client.deleted_ids, [late])
        with self.assertRaises(FluoroError) as gone:
            self.client.get_session(late)
        self.assertEqual(gone.exception.status, 404)
        # close() awaited the stream's task: none is destroyed pending when the client goes.
        ref = weakref.ref(s)
        del s
        with self.assertNoLogs("asyncio"):
            deadline = time.monotonic() + 5
            while ref() is not None and time.monotonic() < deadline:
                gc.collect()  # the create's thread may hold it a moment longer
                time.sleep(0.01)
        self.assertIsNone(ref(), "the session was not collected")

    def test_a_send_racing_close_raises_session_closed(self) -> None:
        s = self.open(WIDE)
        s.next_frame()
        failures: list[BaseException] = []

        def send_until_closed() -> None:
            try:
                while True:
                    s.pose(primary_deg=1)
            except Exception as e:  # SessionClosed; a closed loop's RuntimeError was the bug
                failures.append(e)

        sender = threading.Thread(target=send_until_closed)
        sender.start()
        time.sleep(0.05)
        s.close()
        sender.join(5)
        self.assertEqual([type(e) for e in failures], [SessionClosed])

    def test_the_example_sweep(self) -> None:
        with tempfile.TemporaryDirectory() as out:
            run = subprocess.run(
                [sys.executable, str(DEMO / "example_sweep.py"), "--url", daemon.url, "--out",
                 out, "--frames", "5", "--size", "64", "--fps", "20"],
                capture_output=True, text=True, timeout=60)
            self.assertEqual(run.returncode, 0, run.stderr)
            print("\n" + run.stdout.strip())
            pngs = sorted(pathlib.Path(out).glob("frame_*.png"))
            self.assertEqual(len(pngs), 5)
            for png in pngs:
                data = png.read_bytes()
                self.assertEqual(data[:8], b"\x89PNG\r\n\x1a\n", png)
                self.assertEqual(data[12:16], b"IHDR")
                width, height, depth, colour = struct.unpack(">IIBB", data[16:26])
                self.assertEqual((width, height, depth, colour), (64, 64, 16, 0))
            with open(pathlib.Path(out) / "latency.csv", newline="") as f:
                rows = list(csv.DictReader(f))
            self.assertEqual(len(rows), 5)
            self.assertEqual([float(r["primary_deg"]) for r in rows], [-40, -20, 0, 20, 40])
            for r in rows:
                latency = float(r["latency_ms"])
                self.assertTrue(math.isfinite(latency) and latency > 0, r)
                self.assertGreater(int(r["render_us"]), 0)
            self.assertEqual(len({r["last_seq"] for r in rows}), 5)

    def test_the_gym_loop(self) -> None:
        run = subprocess.run(
            [sys.executable, str(DEMO / "gym_loop.py"), "--url", daemon.url, "--steps", "6",
             "--size", "32"], capture_output=True, text=True, timeout=60)
        self.assertEqual(run.returncode, 0, run.stderr)
        print("\n" + run.stdout.strip())
        self.assertIn("6 steps", run.stdout)
        self.assertIn("observation float32 (32, 32)", run.stdout)


class CrashTest(unittest.TestCase):
    """fluorod killed (SIGKILL) under a session and started again on its port and --state-dir:
    the recreating client continues the session's record from its last checkpoint."""

    def test_a_session_recreated_after_a_crash_continues_its_record(self) -> None:
        with socket.socket() as probe:  # a port to come back on
            probe.bind(("127.0.0.1", 0))
            port = probe.getsockname()[1]
        state = tempfile.TemporaryDirectory(prefix="fluoro-pytest-state-")
        self.addCleanup(state.cleanup)
        args = [*DAEMON_ARGS, "--state-dir", state.name, "--port", str(port)]
        first = start(args)
        client = Client(first.url)
        s = Session(client, WIDE, recreate=True, give_up_s=20)
        second = None
        try:
            s.next_frame()
            time.sleep(2.5)  # pulses, and a checkpoint of them
            old = s.id
            before = client.record(old)
            self.assertGreater(before["pulses"], 20)
            first.proc.kill()
            first.proc.wait()
            first.dir.cleanup()
            second = start(args)
            self.assertEqual(s.wait_event("recreated", timeout_s=20)["was"], old)
            self.assertNotEqual(s.id, old)
            self.assertEqual(s.info()["record_id"], old)
            s.next_frame()
            time.sleep(0.5)  # ten more pulses
            r = client.record(old)
            self.assertEqual((r["id"], r["session"], r["live"]), (old, s.id, True))
            self.assertEqual(r["started"], before["started"])
            self.assertEqual(r["continued_from"], "")  # no --node-id
            # The pulses before the kill, within a checkpoint (a second: 20), then more.
            lost = sum(e["pulses"] for e in r["events"]
                       if e["started"] < before["events"][-1]["ended"])
            self.assertGreaterEqual(lost, before["pulses"] - 21)
            self.assertGreater(r["pulses"], lost)
        finally:
            s.close()
            if second is not None:
                with contextlib.suppress(FluoroError):
                    client.delete_session(s.id)
                stop(second)


class RateLimitTest(unittest.TestCase):
    """A daemon that answers at most 2 controls a second per connection: the rest it drops
    unanswered."""

    rated: Daemon

    @classmethod
    def setUpClass(cls) -> None:
        cls.rated = start([*DAEMON_ARGS, "--max-controls-per-s", "2"])

    @classmethod
    def tearDownClass(cls) -> None:
        stop(cls.rated)

    def test_unanswered_settings_count_as_applied_in_seq_order(self) -> None:
        client = Client(self.rated.url)
        s = Session(client, WIDE, recreate=True, give_up_s=10)
        try:
            s.next_frame()
            # One second's two controls, then two dropped without an answer.
            s.pose(primary_deg=10)
            answered = s.pose(primary_deg=20)
            s.beam(kvp=70)
            s.pose(primary_deg=30)
            busy = s.wait_event("error", where=lambda e: "seq" not in e)
            self.assertEqual(busy["code"], "busy")
            s.wait_event("ack", seq=answered)
            time.sleep(1.2)  # the next second's window
            newer = s.beam(kvp=95)
            refused = s.pose(primary_deg=500)
            s.wait_event("ack", seq=newer)
            s.wait_event("error", seq=refused)
            self.assertFalse(s._pending, "every answer settles the settings before it")
            old = s.id
            client.delete_session(old)
            self.assertEqual(s.wait_event("recreated", timeout_s=15)["was"], old)
            info = s.info()
            self.assertEqual(info["beam"]["kvp"], 95)  # not undone by the older, dropped 70
            self.assertEqual(info["pose"]["primary_deg"], 30)  # dropped: the client meant it
        finally:
            s.close()
            with contextlib.suppress(FluoroError):  # a failed recreate left none
                client.delete_session(s.id)


if __name__ == "__main__":
    if len(sys.argv) > 1 and not sys.argv[1].startswith("-"):
        FLUOROD = sys.argv.pop(1)
    unittest.main(verbosity=2)
