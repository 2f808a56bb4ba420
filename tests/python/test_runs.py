"""Recorded runs end to end: a real fluorod records pedal-down sequences and DSA runs, and each
downloads as a DICOM XA file that dicom3tools' dciodvfy finds no error in, that dcmdump (DCMTK)
reads, and whose frames a second reader (pydicom) finds equal to the frames the session streamed.
`fluoro render --sweep --out run.dcm` is checked the same way.

    /usr/bin/python3 tests/python/test_runs.py FLUOROD FLUORO [unittest options]

Needs python3-websockets, python3-numpy, python3-pydicom, dicom3tools and dcmtk (Debian;
scripts/install-deps.sh --test).
"""

from __future__ import annotations

import io
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import time
import unittest
from typing import Any

import numpy as np
import pydicom
from pydicom.tag import Tag

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import test_client as tc  # noqa: E402  (its Daemon and the client it puts on the path)
from fluoro_client import Client, FluoroError, Session  # noqa: E402

FLUORO = ""
# 64 x 48 pixels of 12.5 mm on a 64x64x60 phantom: small, fast frames.
SPEC = {"detector": {"width_mm": 800, "height_mm": 600, "cols": 64, "rows": 48},
        "format": "raw16", "fps": 20, "stream": "pedal", "record": True}

daemon: tc.Daemon | None = None


def setUpModule() -> None:
    global daemon
    for tool in ("dciodvfy", "dcmdump"):
        if shutil.which(tool) is None:
            raise RuntimeError(f"{tool} is not installed (scripts/install-deps.sh --test)")
    daemon = tc.start(tc.DAEMON_ARGS)


def tearDownModule() -> None:
    if daemon is not None:
        tc.stop(daemon)


def dciodvfy_errors(data: bytes) -> list[str]:
    with tempfile.NamedTemporaryFile(suffix=".dcm") as f:
        f.write(data)
        f.flush()
        out = subprocess.run(["dciodvfy", f.name], capture_output=True, text=True).stderr
    assert "XAImage" in out, out
    return [line for line in out.splitlines() if line.startswith("Error")]


def dcmdump(data: bytes) -> str:
    with tempfile.NamedTemporaryFile(suffix=".dcm") as f:
        f.write(data)
        f.flush()
        r = subprocess.run(["dcmdump", "-M", f.name], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return r.stdout



def frame_times(ds) -> list[float]:
    """Each frame's interval from the one before (the first 0): the Frame Time Vector, or the
    Frame Time repeated when the run had one rate."""
    if "FrameTimeVector" in ds:
        return [float(v) for v in ds.FrameTimeVector]
    return [0.0] + [float(ds.FrameTime)] * (int(ds.NumberOfFrames) - 1)

class RunsTest(tc.SessionTest):
    def daemon_url(self) -> str:
        assert daemon is not None
        return daemon.url

    def open(self, spec: dict[str, Any], client: Client | None = None,
             **options: Any) -> Session:
        s = super().open(spec, client, max_frames=256, **options)
        s.wait_event("state")
        return s

    def finished_runs(self, client: Client, sid: str, count: int) -> list[dict[str, Any]]:
        """The session's runs once `count` of them exist, none is still recording and their
        frames stay as they are for 0.3 s (a frame rendered with the pedal down may still be
        on its way to the recorder after the release)."""
        deadline = time.monotonic() + 10
        last = None
        while True:
            runs = client.runs(sid)
            if len(runs) >= count and not any(r["recording"] for r in runs):
                if runs == last:
                    return runs
                last = runs
                time.sleep(0.3)
                continue
            if time.monotonic() > deadline:
                self.fail(f"runs did not finish: {runs}")
            time.sleep(0.05)

    def pedal_run(self, s: Session, frames: int) -> list[Any]:
        s.pedal(True)
        got = [s.next_frame() for _ in range(frames)]
        s.pedal(False)
        return got

    def test_a_fluoroscopy_run_holds_the_frames_the_session_streamed(self) -> None:
        s = self.open(SPEC)
        streamed = self.pedal_run(s, 8)
        runs = self.finished_runs(self.client, s.id, 1)
        self.assertEqual(len(runs), 1)
        run = runs[0]
        self.assertEqual(run["run"], 1)
        self.assertGreaterEqual(run["frames"], 8)
        self.assertEqual((run["subtraction"], run["masks"], run["truncated"]), ("off", 0, False))
        self.assertEqual((run["cols"], run["rows"]), (64, 48))
        self.assertEqual(run["bytes"], run["frames"] * 64 * 48 * 2)
        self.assertEqual(run["dicom"], f"/v1/sessions/{s.id}/runs/1")
        data = self.client.run_dicom(s.id, 1)
        self.assertEqual(dciodvfy_errors(data), [])
        dump = dcmdump(data)
        self.assertIn(f"(0028,0008) IS [{run['frames']}]", dump)
        self.assertIn("(0008,0060) CS [XA]", dump)

        ds = pydicom.dcmread(io.BytesIO(data))
        self.assertEqual(ds.SOPClassUID, "1.2.840.10008.5.1.4.1.1.12.1")
        self.assertEqual(ds.PatientName, "TRAINING^PATIENT")
        pixels = ds.pixel_array
        self.assertEqual(pixels.shape, (run["frames"], 48, 64))
        # A C-arm at rest without noise: every frame streamed equals the recorded ones, to the
        # last bit (the same 16-bit display image in the same window).
        for f in streamed:
            self.assertEqual(f.header.format, "raw16")
            np.testing.assert_array_equal(pixels[0], f.image)
        np.testing.assert_array_equal(pixels[-1], pixels[0])
        self.assertGreater(int(pixels[0].max()) - int(pixels[0].min()), 30000)  # not blank

        self.assertEqual(ds.PositionerMotion, "STATIC")
        self.assertEqual(float(ds.PositionerPrimaryAngle), 0.0)
        self.assertEqual(float(ds.DistanceSourceToDetector), 1100.0)
        self.assertEqual(float(ds.DistanceSourceToPatient), 750.0)
        self.assertEqual([float(v) for v in ds.ImagerPixelSpacing], [12.5, 12.5])
        self.assertEqual(float(ds.KVP), 80.0)
        self.assertEqual(ds.RadiationSetting, "SC")
        self.assertEqual(int(ds.CineRate), 20)
        # The frame times add up to the run's duration; the first is 0. A vector when ticks
        # were skipped, else one Frame Time.
        times = frame_times(ds)
        self.assertEqual(times[0], 0.0)
        self.assertTrue(all(t > 0 for t in times[1:]), times)
        self.assertAlmostEqual(sum(times) / 1000, run["duration_s"], delta=1e-3)
        # The run's dose, in the file and the list: the session's total covers it.
        info = self.client.get_session(s.id)
        self.assertEqual(info["record"], True)
        self.assertGreater(run["air_kerma_mgy"], 0)
        self.assertLessEqual(run["air_kerma_mgy"], info["air_kerma_mgy"] + 1e-9)
        self.assertAlmostEqual(float(ds.EntranceDoseInmGy), run["air_kerma_mgy"],
                               delta=1e-6 + 1e-6 * run["air_kerma_mgy"])
        self.assertAlmostEqual(float(ds.ImageAndFluoroscopyAreaDoseProduct),
                               run["dap_gy_cm2"] * 10, delta=1e-6 + 1e-6 * run["dap_gy_cm2"])
        # Downloaded again, the same instance; a second pedal press is a second run of the
        # same study.
        again = pydicom.dcmread(io.BytesIO(self.client.run_dicom(s.id, 1)))
        self.assertEqual((again.SOPInstanceUID, again.SeriesInstanceUID),
                         (ds.SOPInstanceUID, ds.SeriesInstanceUID))
        self.pedal_run(s, 3)
        runs = self.finished_runs(self.client, s.id, 2)
        self.assertEqual([r["run"] for r in runs], [1, 2])
        second = pydicom.dcmread(io.BytesIO(self.client.run_dicom(s.id, 2)))
        self.assertEqual(second.StudyInstanceUID, ds.StudyInstanceUID)
        self.assertNotEqual(second.SeriesInstanceUID, ds.SeriesInstanceUID)
        self.assertEqual(int(second.SeriesNumber), 2)

    def test_a_moving_c_arm_gives_per_frame_angles(self) -> None:
        s = self.open({**SPEC, "stream": "continuous", "record": False})
        s.pose(primary_deg=-20)
        s.wait_frame(s.pose(primary_deg=-20))
        self.client.update_session(s.id, {"record": True})
        sent = [-20.0 + 5 * k for k in range(9)]
        for a in sent:
            s.wait_frame(s.pose(primary_deg=a))
        self.client.update_session(s.id, {"record": False})
        run = self.finished_runs(self.client, s.id, 1)[-1]
        ds = pydicom.dcmread(io.BytesIO(self.client.run_dicom(s.id, run["run"])))
        self.assertEqual(dciodvfy_errors(self.client.run_dicom(s.id, run["run"])), [])
        self.assertEqual(ds.PositionerMotion, "DYNAMIC")
        # PS3.3 C.8.7.5.1.3: each frame's angle is the first frame's plus its increment.
        angles = float(ds.PositionerPrimaryAngle) + np.array(
            [float(v) for v in ds.PositionerPrimaryAngleIncrement])
        self.assertEqual(len(angles), run["frames"])
        self.assertAlmostEqual(angles[0], -20, places=6)
        self.assertAlmostEqual(angles[-1], 20, places=6)
        self.assertTrue(np.all(np.diff(angles) >= -1e-9), angles)  # in frame order
        for a in angles:
            self.assertTrue(any(abs(a - b) < 1e-6 for b in sent), (a, sent))
        self.assertEqual([float(v) for v in ds.PositionerSecondaryAngleIncrement],
                         [0.0] * run["frames"])

    def test_a_dsa_run_keeps_native_frames_and_its_mask(self) -> None:
        s = self.open({**SPEC, "subtraction": "dsa"})
        s.pedal(True)
        for _ in range(3):
            s.next_frame()
        s.wait_event("injection", seq=s.inject(label=tc.AORTA, rate_ml_s=15, duration_s=2))
        time.sleep(2.0)
        s.pedal(False)
        run = self.finished_runs(self.client, s.id, 1)[0]
        self.assertEqual((run["subtraction"], run["masks"]), ("dsa", 1))
        data = self.client.run_dicom(s.id, 1)
        self.assertEqual(dciodvfy_errors(data), [])
        ds = pydicom.dcmread(io.BytesIO(data))
        self.assertEqual(ds.RecommendedViewingMode, "SUB")
        self.assertEqual(ds.RadiationSetting, "GR")
        self.assertEqual(ds.ContrastBolusAgent, "IODINE")
        mask = ds.MaskSubtractionSequence[0]
        self.assertEqual(mask.MaskOperation, "AVG_SUB")
        self.assertEqual(int(mask.MaskFrameNumbers), 1)
        self.assertEqual([int(v) for v in mask.ApplicableFrameRange], [1, run["frames"]])
        # The stored frames are native; subtracted in the viewer's way, the background cancels
        # and the filled aorta stands out (darker: more attenuation in the fluoroscopy look).
        px = ds.pixel_array.astype(np.int64)
        diff = px[-1] - px[0]
        self.assertLess(np.median(np.abs(diff)), 50)
        self.assertLess(diff.min(), -2000)
        self.assertGreater(int(np.abs(px[0] - px[-1]).max()), 2000)  # not the subtracted stream

    def test_hostile_requests_name_the_problem(self) -> None:
        s = self.open(SPEC)
        base = f"/v1/sessions/{s.id}/runs"
        for which in ("abc", "0", "99999999999999999999", "1%00", "-1", "1e3"):
            with self.assertRaises(FluoroError) as e:
                self.client.request("GET", f"{base}/{which}")
            self.assertEqual((e.exception.status, e.exception.field), (404, "run"), which)
        with self.assertRaises(FluoroError) as e:
            self.client.request("GET", f"{base}/1")  # nothing recorded yet
        self.assertIn("no run", e.exception.message)
        with self.assertRaises(FluoroError) as e:
            self.client.request("POST", base, {})
        self.assertEqual(e.exception.status, 405)
        with self.assertRaises(FluoroError) as e:
            self.client.request("GET", "/v1/sessions/s0000/runs")
        self.assertEqual((e.exception.status, e.exception.field), (404, "id"))
        with self.assertRaises(FluoroError) as e:
            self.client.update_session(s.id, {"record": "yes"})
        self.assertEqual((e.exception.status, e.exception.field), (400, "record"))
        seq = s.send("record", on=1)
        err = s.wait_event("error", seq=seq)
        self.assertEqual(err["field"], "on")
        self.assertEqual(self.client.runs(s.id), [])  # and the session still streams
        self.assertEqual(len(self.pedal_run(s, 2)), 2)

    def test_the_recording_budget_bounds_memory(self) -> None:
        # 20 KiB: three 64 x 48 frames of 6 KiB.
        small = tc.start([*tc.DAEMON_ARGS, "--max-recording-mib", "0.02"])
        try:
            client = Client(small.url)
            s = self.open(SPEC, client)
            self.pedal_run(s, 8)
            run = self.finished_runs(client, s.id, 1)[0]
            self.assertEqual((run["frames"], run["truncated"]), (3, True))
            self.assertEqual(dciodvfy_errors(client.run_dicom(s.id, 1)), [])
            # The next run makes room by dropping this session's oldest finished one.
            self.pedal_run(s, 8)
            runs = self.finished_runs(client, s.id, 1)
            self.assertEqual([(r["run"], r["frames"], r["truncated"]) for r in runs], [(2, 3, True)])
            listed = client._json("GET", f"/v1/sessions/{s.id}/runs")
            self.assertLessEqual(listed["recording_used_bytes"], listed["recording_budget_bytes"])
            with self.assertRaises(FluoroError) as e:
                client.run_dicom(s.id, 1)
            self.assertEqual(e.exception.status, 404)
            s.close()
        finally:
            tc.stop(small)

    def test_the_dose_report_reads_as_the_record(self) -> None:
        """The RDSR (TID 10001) as pydicom reads it: its accumulated totals and each irradiation
        event's dose, pulses and tube equal the session's record, in the template's units."""
        s = self.open(SPEC)
        self.pedal_run(s, 6)                       # acquisition (record is on): run 1
        self.client.update_session(s.id, {"record": False})
        self.pedal_run(s, 4)                       # fluoroscopy
        self.finished_runs(self.client, s.id, 1)
        time.sleep(0.3)
        live = pydicom.dcmread(io.BytesIO(self.client.rdsr(s.id)))
        self.assertEqual(live.CompletionFlag, "PARTIAL")
        self.assertEqual(self.client.record_run(s.id, 1), self.client.run_dicom(s.id, 1),
                         "a live record's run is its session's")
        self.client.delete_session(s.id)
        record = self.client.record(s.id)
        self.assertFalse(record["live"])
        self.assertEqual([(r["stored"], r["dicom"]) for r in record["runs"]], [(False, None)],
                         "without --state-dir a run ends with its session")
        data = self.client.rdsr(s.id)
        self.assertEqual(self.client.rdsr(s.id), data, "an ended record's report is one instance")
        with tempfile.NamedTemporaryFile(suffix=".dcm") as f:
            f.write(data)
            f.flush()
            out = subprocess.run(["dciodvfy", f.name], capture_output=True, text=True).stderr
            dump = subprocess.run(["dsrdump", f.name], capture_output=True, text=True)
        self.assertIn("XRayRadiationDoseSR", out)
        self.assertEqual([l for l in out.splitlines() if l.startswith(("Error", "Warning"))], [])
        self.assertEqual(dump.returncode, 0, dump.stderr)
        self.assertIn("X-Ray Radiation Dose Report", dump.stdout)

        ds = pydicom.dcmread(io.BytesIO(data))
        self.assertEqual(ds.SOPClassUID, "1.2.840.10008.5.1.4.1.1.88.67")
        self.assertEqual(ds.CompletionFlag, "COMPLETE")
        self.assertEqual(ds.StudyInstanceUID, record["dicom"]["study_uid"])
        self.assertEqual(ds.SOPInstanceUID, record["dicom"]["report_sop_uid"])

        def items(seq: Any) -> list[tuple[str, Any]]:
            return [(i.ConceptNameCodeSequence[0].CodeMeaning, i) for i in seq]

        def num(item: Any) -> float:
            return float(item.MeasuredValueSequence[0].NumericValue)

        root = dict(items(ds.ContentSequence))
        self.assertEqual(ds.ConceptNameCodeSequence[0].CodeValue, "113701")
        self.assertEqual(ds.ContentTemplateSequence[0].TemplateIdentifier, "10001")
        acc = {k: num(v) for k, v in items(root["Accumulated X-Ray Dose Data"].ContentSequence)
               if v.ValueType == "NUM"}

        def close(a: float, b: float) -> None:
            self.assertAlmostEqual(a, b, delta=1e-9 * max(abs(b), 1e-12) + 1e-15)

        close(acc["Dose Area Product Total"], record["dap_gy_cm2"] * 1e-4)
        close(acc["Dose (RP) Total"], record["air_kerma_mgy"] * 1e-3)
        close(acc["Fluoro Dose Area Product Total"], record["fluoroscopy"]["dap_gy_cm2"] * 1e-4)
        close(acc["Fluoro Dose (RP) Total"], record["fluoroscopy"]["air_kerma_mgy"] * 1e-3)
        close(acc["Acquisition Dose (RP) Total"], record["acquisition"]["air_kerma_mgy"] * 1e-3)
        close(acc["Total Fluoro Time"], record["fluoroscopy"]["time_s"])
        close(acc["Total Acquisition Time"], record["acquisition"]["time_s"])
        self.assertEqual(acc["Total Number of Radiographic Frames"],
                         record["acquisition"]["pulses"])
        events = [v for k, v in items(ds.ContentSequence) if k == "Irradiation Event X-Ray Data"]
        self.assertEqual(len(events), len(record["events"]))
        self.assertEqual(len(events), 2)
        for item, want in zip(events, record["events"]):
            got = dict(items(item.ContentSequence))
            kind = got["Irradiation Event Type"].ConceptCodeSequence[0].CodeMeaning
            self.assertEqual(kind, {"acquisition": "Stationary Acquisition",
                                    "fluoroscopy": "Fluoroscopy"}[want["kind"]])
            self.assertEqual(got["Irradiation Event UID"].UID, want["uid"])
            close(num(got["Dose Area Product"]), want["dap_gy_cm2"] * 1e-4)
            close(num(got["Dose (RP)"]), want["air_kerma_mgy"] * 1e-3)
            self.assertEqual(num(got["Number of Pulses"]), want["pulses"])
            close(num(got["KVP"]), want["kvp"])
            close(num(got["Pulse Rate"]), 20)
            close(num(got["Irradiation Duration"]), want["pulses"] / 20)
        # Another trainee's, or none: refused by name.
        with self.assertRaises(FluoroError) as e:
            self.client.rdsr("s" + "0" * 32)
        self.assertEqual((e.exception.status, e.exception.field), (404, "id"))

    def test_fluoro_render_writes_a_sweep_as_one_run(self) -> None:
        with tempfile.TemporaryDirectory() as d:
            out = pathlib.Path(d) / "sweep.dcm"
            rdsr = pathlib.Path(d) / "dose.dcm"
            r = subprocess.run([FLUORO, "render", "--phantom", "--dims", "32x32x32",
                                "--detector-pixels", "64x48", "--sweep", "-10:10:5", "--fps",
                                "15", "--out", str(out), "--rdsr", str(rdsr)],
                               capture_output=True, text=True)
            self.assertEqual(r.returncode, 0, r.stderr)
            data = out.read_bytes()
            report = subprocess.run(["dciodvfy", str(rdsr)], capture_output=True,
                                    text=True).stderr
            self.assertIn("XRayRadiationDoseSR", report)
            self.assertEqual([line for line in report.splitlines()
                              if line.startswith(("Error", "Warning"))], [])
            dose = pydicom.dcmread(rdsr)
        self.assertEqual(dciodvfy_errors(data), [])
        ds = pydicom.dcmread(io.BytesIO(data))
        # The sweep's dose report: one acquisition event of its 5 pulses, the run's study, and
        # the run's own dose in the template's units (dGy cm^2 and mGy in the run's file).
        self.assertEqual(dose.StudyInstanceUID, ds.StudyInstanceUID)
        events = [i for i in dose.ContentSequence
                  if i.ConceptNameCodeSequence[0].CodeValue == "113706"]
        self.assertEqual(len(events), 1)
        got = {i.ConceptNameCodeSequence[0].CodeMeaning: i for i in events[0].ContentSequence}
        value = lambda name: float(got[name].MeasuredValueSequence[0].NumericValue)  # noqa: E731
        self.assertEqual(value("Number of Pulses"), 5)
        self.assertEqual(value("Positioner Primary Angle"), -10)
        self.assertEqual(value("Positioner Primary End Angle"), 10)
        self.assertAlmostEqual(value("Irradiation Duration"), 5 / 15, places=9)
        self.assertAlmostEqual(value("Dose (RP)") * 1000, float(ds.EntranceDoseInmGy),
                               delta=1e-6 * float(ds.EntranceDoseInmGy))
        self.assertAlmostEqual(value("Dose Area Product") * 1e5,
                               float(ds.ImageAndFluoroscopyAreaDoseProduct),
                               delta=1e-6 * float(ds.ImageAndFluoroscopyAreaDoseProduct))
        self.assertEqual(int(ds.NumberOfFrames), 5)
        self.assertEqual(ds.pixel_array.shape, (5, 48, 64))
        self.assertEqual(float(ds.PositionerPrimaryAngle), -10.0)
        self.assertEqual([float(v) for v in ds.PositionerPrimaryAngleIncrement],
                         [0, 5, 10, 15, 20])
        # One rate: a Frame Time, not a vector.
        self.assertNotIn("FrameTimeVector", ds)
        self.assertEqual(ds.FrameIncrementPointer, Tag(0x0018, 0x1063))  # Frame Time
        self.assertAlmostEqual(float(ds.FrameTime), 66.667, places=3)
        # Exposure over the run (C.8.7.2.1.1): 5 pulses of 8 ms at 10 mA.
        self.assertEqual(int(ds.ExposureTime), 40)
        self.assertEqual(int(ds.ExposureInuAs), 400)
        self.assertEqual(float(ds.AveragePulseWidth), 8.0)
        self.assertGreater(float(ds.EntranceDoseInmGy), 0)
        # The frames differ as the C-arm turns.
        px = ds.pixel_array.astype(np.int64)
        for k in range(4):
            self.assertGreater(np.abs(px[k] - px[k + 1]).max(), 1000, k)

    def test_fluoro_render_carries_a_dicom_cts_patient_only_when_asked(self) -> None:
        data = pathlib.Path(os.environ.get("FLUORO_DATA_DIR") or
                            pathlib.Path(__file__).resolve().parents[3] / "shared" / "data")
        abdomen = data / "ct" / "abdomen_ct_pancreatic_ct_cbct_seg_001"
        if not abdomen.is_dir():
            self.skipTest(f"real CT absent: {abdomen} not found (set FLUORO_DATA_DIR)")
        with tempfile.TemporaryDirectory() as d:
            ct = pathlib.Path(d) / "ct"
            ct.mkdir()
            for f in sorted(abdomen.glob("*.dcm"))[:6]:  # six real slices: a quick load
                shutil.copy(f, ct / f.name)
            names = []
            for who in ("anonymous", "patient"):
                out = pathlib.Path(d) / f"{who}.dcm"
                r = subprocess.run([FLUORO, "render", "--volume", str(ct), "--detector-pixels",
                                    "32x24", "--sweep", "0:10:2", "--out", str(out),
                                    "--runs-identity", who], capture_output=True, text=True)
                self.assertEqual(r.returncode, 0, r.stderr)
                ds = pydicom.dcmread(out)
                self.assertEqual(dciodvfy_errors(out.read_bytes()), [])
                names.append((str(ds.PatientName), str(ds.PatientID), str(ds.PatientSex)))
        self.assertEqual(names[0], ("TRAINING^PATIENT", "FLUORO-TRAINING", ""))
        self.assertEqual(names[1], ("Pancreas-CT-CB_001", "Pancreas-CT-CB_001", "M"))


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if not a.startswith("-")]
    if len(args) < 2:
        sys.exit("usage: test_runs.py FLUOROD FLUORO [unittest options]")
    tc.FLUOROD, FLUORO = args[0], args[1]
    sys.argv = [sys.argv[0], *[a for a in sys.argv[1:] if a.startswith("-")]]
    unittest.main(verbosity=2)
