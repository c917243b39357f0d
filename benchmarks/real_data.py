"""Accuracy on the real IMU + GNSS recordings in ``../shared/data/real/`` (one folder a kit).

Each kit holds a raw IMU CSV (``imu.csv``), the receiver's log (``gnss.nmea``, else
``gnss.ubx``, an RTKLIB solution ``gnss.pos`` or the KF-GINS text ``gnss_1hz.txt``; and its
copy with the outages, e.g. ``gnss_outage.nmea`` with no-fix sentences inside the kit's
``outages.json`` windows; where a kit has no such copy of its log, the epochs strictly inside
the windows are withheld here, :func:`withhold_nmea`, :func:`withhold_ubx`,
:func:`withhold_pos`, :func:`withhold_text`), a
reference trajectory (``reference.txt``), the kit's mounting and lever arm (``meta.json``) and
KF-GINS's figures on the same data (``kfgins/baseline.json``). For every kit this script does
what a user does, with the default processing (no ``--config``, no options):

    insgps ingest --imu imu.csv --gps gnss.nmea        --imu-rotation R,P,Y --lever-arm X,Y,Z
    insgps ingest --imu imu.csv --gps gnss_outage.nmea --imu-rotation R,P,Y --lever-arm X,Y,Z
    insgps process <each> --variants all

The mounting is the kit's IMU-to-body matrix written as insgps's ``--imu-rotation``
(roll, pitch, yaw of ``C_vb = Rz(yaw) Ry(pitch) Rx(roll)``, ``docs/config.md``); nothing else
of ``meta.json`` is given (no time offset, no initial state, no noise). Each variant's
``/nav/<variant>/state`` (the IMU point) is scored with the kit's own scorer
``../tools/eval_nav.py`` (imported, not copied), with the kit's lever arm, exactly as the kit's
README scores KF-GINS:

- ``rms_of_max_h_m``: the RMS over the outage windows of the maximum horizontal error, from
  the run with the outages;
- ``h_rms_gnss_m``: the horizontal RMS with GNSS (10 s after each window excluded), from the
  run with every fix;
- ``heading_rms_deg`` / ``heading_mean_deg``: yaw minus the reference's velocity course above
  3 m/s (the scorer's default), from the run with every fix (null where the kit never moves
  that fast);
- ``rejected_fraction``: GPS epochs with a rejected innovation / fixes, run with every fix;
- ``nis_mean`` / ``nis_consistent``: the GNSS position innovations' mean NIS per degree of
  freedom and whether it is inside its 95 % interval (``process --json``).

``--json`` prints one JSON object ``{"kits": {KIT: {"default_variant": NAME, "kfgins": {...},
"variants": {NAME: {...}}}}}``. The targets of the real-data work are printed beside the
figures: default variant ``rms_of_max_h_m`` <= 0.5 x KF-GINS's, ``h_rms_gnss_m`` <= 1.5 x
KF-GINS's, fixes rejected <= 1 %.

    uv run python benchmarks/real_data.py [--kits DIR] [--variants all] [--json] [--keep DIR] [--tune]

``--tune`` also runs ``insgps tune`` on each kit's recording with the outages (what a user
has) and processes both runs with the tuned configuration, the rows "KIT (tuned)", and with
the configuration from the static Allan alone (``insgps tune --static-config``: white noise
and bias instability of the recording's longest rest), the rows "KIT (static Allan)". The tune's targets per kit (tuned beats the static Allan
alone; tuned <= 0.5 x KF-GINS) follow the table, and ``tune_checks`` in the JSON.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

DEFAULT_KITS = ROOT.parent / "shared" / "data" / "real"


def _scorer(kits: Path):
    path = kits / "tools" / "eval_nav.py"
    if not path.is_file():
        raise SystemExit(f"{path}: the kits' scorer is missing")
    spec = importlib.util.spec_from_file_location("eval_nav", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


#: A kit's GNSS log, in order of preference, and the name of its copy with the outages.
GNSS_FILES = {"gnss.nmea": "gnss_outage.nmea", "gnss.ubx": "gnss_outage.ubx", "gnss.pos": "gnss_outage.pos",
              "gnss_1hz.txt": "gnss_1hz_outage.txt"}
#: NMEA sentences and the field of their UTC time (hhmmss.ss).
NMEA_TIME_FIELD = {"GGA": 1, "RMC": 1, "GNS": 1, "GST": 1, "ZDA": 1, "GLL": 5, "GBS": 1}


def kit_dirs(kits: Path) -> list[Path]:
    """The kit folders: an IMU CSV, a GNSS log (:data:`GNSS_FILES`), outage windows, a
    reference and meta.json."""
    need = ("imu.csv", "outages.json", "reference.txt", "meta.json")
    return sorted(d for d in kits.iterdir() if d.is_dir() and all((d / n).is_file() for n in need)
                  and kit_gnss(d) is not None)


def kit_gnss(kit: Path) -> Path | None:
    """The kit's GNSS log with every fix (the first of :data:`GNSS_FILES` it has)."""
    return next((kit / n for n in GNSS_FILES if (kit / n).is_file()), None)


def _sow_of_tod(tod_gps: float, ref_sow: float) -> float:
    """The GPS seconds of week of a GPS time of day, on the day nearest ``ref_sow``."""
    day = math.floor(ref_sow / 86400.0)
    return min(((day + k) * 86400.0 + tod_gps for k in (-1, 0, 1)), key=lambda x: abs(x - ref_sow))


class _NmeaWithholder:
    """Line by line, whether an NMEA sentence belongs to an epoch strictly inside a window
    (``start < t < end``, GPS sow; the kits' outage definition): a sentence with a UTC time
    (:data:`NMEA_TIME_FIELD`) opens an epoch, the untimed ones (VTG, GSA, GSV, ...) belong to
    the epoch before them. ``epochs``: the epochs withheld so far."""

    def __init__(self, windows: list, week: int, ref_sow: float) -> None:
        from pipeline.formats.textlogs import GPS_EPOCH_UNIX_S, WEEK_S, leap_seconds_at_utc

        t_ns = np.array([int((GPS_EPOCH_UNIX_S + week * WEEK_S + ref_sow) * 1e9)], dtype=np.int64)
        self.leap = float(np.asarray(leap_seconds_at_utc(t_ns)).reshape(-1)[0])
        self.windows = [(float(w["start"]), float(w["end"])) for w in windows]
        self.last, self.drop, self.cur, self.epochs = float(ref_sow), False, None, 0

    def inside(self, sow: float) -> bool:
        return any(a < sow < b for a, b in self.windows)

    def keep(self, line: bytes) -> bool:
        txt = line.decode("ascii", "replace").strip()
        if txt.startswith("$") and len(txt) > 6:
            f = txt.split("*")[0].split(",")
            i = NMEA_TIME_FIELD.get(f[0][3:6] if len(f[0]) >= 6 else "")
            if i is not None and len(f) > i and len(f[i]) >= 6:
                try:
                    tod = int(f[i][0:2]) * 3600 + int(f[i][2:4]) * 60 + float(f[i][4:])
                except ValueError:
                    tod = None
                if tod is not None:
                    sow = _sow_of_tod((tod + self.leap) % 86400.0, self.last)
                    self.last = sow
                    self.drop = self.inside(sow)
                    if self.drop and sow != self.cur:
                        self.epochs += 1
                    self.cur = sow
        return not self.drop


def withhold_nmea(src: Path, dst: Path, windows: list, week: int, ref_sow: float) -> int:
    """Copy of an NMEA log without the epochs strictly inside a window
    (:class:`_NmeaWithholder`). Returns the epochs withheld."""
    w = _NmeaWithholder(windows, week, ref_sow)
    dst.write_bytes(b"".join(line for line in src.read_bytes().splitlines(keepends=True) if w.keep(line)))
    return w.epochs


def withhold_ubx(src: Path, dst: Path, windows: list, week: int, ref_sow: float) -> int:
    """Copy of a u-blox log without the epochs strictly inside a window: the NAV-class frames
    (their ``iTOW``, ms of the GPS week, opens the payload) and the NMEA sentences of a mixed
    stream (:class:`_NmeaWithholder`) of those epochs; every other byte is kept (RXM and the
    like carry no fix). Returns the NAV-PVT frames withheld."""
    buf = src.read_bytes()
    w = _NmeaWithholder(windows, week, ref_sow)
    out = bytearray()
    n = i = 0
    while i < len(buf):
        if buf[i] == 0xB5 and i + 6 <= len(buf) and buf[i + 1] == 0x62:
            end = i + 8 + int.from_bytes(buf[i + 4:i + 6], "little")
            if end > len(buf):
                out.extend(buf[i:])
                break
            if buf[i + 2] == 0x01 and end - i >= 12 and w.inside(int.from_bytes(buf[i + 6:i + 10], "little") * 1e-3):
                n += int(buf[i + 3] == 0x07)  # NAV-PVT
            else:
                out.extend(buf[i:end])
            i = end
        elif buf[i:i + 1] == b"$":
            j = buf.find(b"\n", i)
            j = len(buf) if j < 0 else j + 1
            if w.keep(buf[i:j]):
                out.extend(buf[i:j])
            i = j
        else:
            out.append(buf[i])
            i += 1
    dst.write_bytes(bytes(out))
    return n


def withhold_text(src: Path, dst: Path, windows: list) -> int:
    """Copy of a KF-GINS GNSS text log (first column GPS sow) without the rows strictly inside
    a window. Returns the rows withheld."""
    out, n = [], 0
    for line in src.read_text().splitlines(keepends=True):
        f = line.split()
        try:
            sow = float(f[0]) if f else None
        except ValueError:
            sow = None
        if sow is not None and any(float(w["start"]) < sow < float(w["end"]) for w in windows):
            n += 1
            continue
        out.append(line)
    dst.write_text("".join(out))
    return n


def withhold_pos(src: Path, dst: Path, windows: list, week: int) -> int:
    """Copy of an RTKLIB solution file without the solutions strictly inside a window (their
    time in the file's time system, GPST / UTC / JST, calendar or week / tow); the header
    lines stay. Returns the rows withheld."""
    from pipeline.formats.rtklib import columns_of_header, row_time_utc_ns

    out, n, system = [], 0, "GPST"
    for line in src.read_text().splitlines(keepends=True):
        s = line.strip()
        if s.startswith("%"):
            try:
                system = columns_of_header(s)[0]
            except ValueError:
                pass
        elif s:
            sow = float(_sow(np.array([row_time_utc_ns(s.split(), system)[0]]), week)[0])
            if any(float(w["start"]) < sow < float(w["end"]) for w in windows):
                n += 1
                continue
        out.append(line)
    dst.write_text("".join(out))
    return n


def outage_gnss(kit: Path, gnss: Path, windows: list, work: Path, week: int, ref_sow: float, say) -> Path:
    """The GNSS log of the run with the outages: the kit's own copy (:data:`GNSS_FILES`) when
    it has one, else ``gnss`` with the windows' epochs withheld here (NMEA, UBX, RTKLIB .pos or
    KF-GINS text)."""
    own = kit / GNSS_FILES[gnss.name]
    if own.is_file():
        return own
    dst = work / f"{kit.name}.{GNSS_FILES[gnss.name]}"
    if gnss.suffix == ".nmea":
        n = withhold_nmea(gnss, dst, windows, week, ref_sow)
    elif gnss.suffix == ".txt":
        n = withhold_text(gnss, dst, windows)
    elif gnss.suffix == ".pos":
        n = withhold_pos(gnss, dst, windows, week)
    else:
        n = withhold_ubx(gnss, dst, windows, week, ref_sow)
    say(f"{kit.name}: {own.name} made from {gnss.name} ({n} epochs withheld in {len(windows)} windows)")
    return dst


def _kit_rpy_matrix(rpy_deg) -> np.ndarray:
    """The IMU-to-body matrix of the kits' angle convention, ``v_body = Rx(roll) Ry(pitch)
    Rz(yaw) v_imu`` with ``Rx(a) = [[1,0,0],[0,c,s],[0,-s,c]]``, ``Ry(a) = [[c,0,-s],[0,1,0],
    [s,0,c]]``, ``Rz(a) = [[c,s,0],[-s,c,0],[0,0,1]]`` (``imu_to_body_convention`` of a kit's
    meta.json)."""
    r, p, y = np.radians(np.asarray(rpy_deg, dtype=np.float64).reshape(3))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, sr], [0.0, -sr, cr]])
    Ry = np.array([[cp, 0.0, -sp], [0.0, 1.0, 0.0], [sp, 0.0, cp]])
    Rz = np.array([[cy, sy, 0.0], [-sy, cy, 0.0], [0.0, 0.0, 1.0]])
    return Rx @ Ry @ Rz


def kit_mounting(meta: dict) -> tuple[list[float], list[float]]:
    """(--imu-rotation roll, pitch, yaw in deg, --lever-arm) from a kit's meta.json: its
    IMU-to-body matrix (``imu_to_body_matrix``, or ``imu_to_body_rotation`` as a 3 x 3
    matrix), else its angles (``imu_to_body_rotation_rpy_deg``, or ``imu_to_body_rotation``
    as three angles) in the kits' convention (:func:`_kit_rpy_matrix`), else identity."""
    from navcore.ins.rotations import euler_from_dcm

    C = meta.get("imu_to_body_matrix", meta.get("imu_to_body_rotation"))
    if C is not None and np.asarray(C, dtype=np.float64).size == 3:
        C = _kit_rpy_matrix(C)
    elif C is None and meta.get("imu_to_body_rotation_rpy_deg") is not None:
        C = _kit_rpy_matrix(meta["imu_to_body_rotation_rpy_deg"])
    C = np.eye(3) if C is None else np.asarray(C, dtype=np.float64).reshape(3, 3)
    rpy = [float(np.degrees(x)) for x in euler_from_dcm(C)]
    lever = [float(x) for x in meta.get("antenna_lever_arm_body_frd_m", [0.0, 0.0, 0.0])]
    return rpy, lever


def _sow(t_ns: np.ndarray, week: int) -> np.ndarray:
    from pipeline.formats.textlogs import GPS_EPOCH_UNIX_S, WEEK_S, leap_seconds_at_utc

    t_ns = np.asarray(t_ns, np.int64)
    gps_s = t_ns * 1e-9 + leap_seconds_at_utc(t_ns) - GPS_EPOCH_UNIX_S
    return gps_s - week * WEEK_S


def trajectory(nav_path: Path, variant: str, week: int) -> dict:
    """A variant's state channel as the scorer's trajectory dict (time in GPS sow)."""
    from pipeline.tables.frames import read_frame

    s = read_frame(str(nav_path), f"/nav/{variant}/state")
    t = _sow(s["t_ns"].to_numpy(), week)
    return dict(t=t, lat=s["lat_deg"].to_numpy(), lon=s["lon_deg"].to_numpy(), h=s["height_m"].to_numpy(),
                vn=s["vel_n_m_per_s"].to_numpy(), ve=s["vel_e_m_per_s"].to_numpy(),
                vd=s["vel_d_m_per_s"].to_numpy(), roll=s["roll_deg"].to_numpy(),
                pitch=s["pitch_deg"].to_numpy(), yaw=s["yaw_deg"].to_numpy(), format="insgps")


def run_kit(kit: Path, scorer, variants: str, work: Path, say, tune: str | None = None) -> dict:
    """Ingest, process and score one kit; ``tune`` = ``"tuned"`` processes with ``insgps tune``'s
    configuration, ``"static"`` with its configuration from the static Allan alone."""
    from pipeline.formats.ingest import ingest_captures
    from pipeline.processing.process import process_recording

    meta = json.loads((kit / "meta.json").read_text())
    week = int(meta["gps_week"])
    rpy, lever = kit_mounting(meta)
    windows = json.loads((kit / "outages.json").read_text())["windows"]
    truth = scorer.load_truth(str(kit / "reference.txt"))
    base = json.loads((kit / "kfgins" / "baseline.json").read_text()) if (kit / "kfgins" / "baseline.json").is_file() else {}
    runs = {}
    cfg_path = None
    tune_info = None
    gnss_all = kit_gnss(kit)
    ref_sow = float(meta.get("start_sow", windows[0]["start"] if windows else 0.0))
    gnss_out = outage_gnss(kit, gnss_all, windows, work, week, ref_sow, say)
    for name, gnss in (("outage", gnss_out), ("all", gnss_all)):
        rec = work / f"{kit.name}.{name}.mcap"
        nav = work / f"{kit.name}.{name}.nav.mcap"
        t0 = time.perf_counter()
        ingest_captures(kit / "imu.csv", gnss, rec, imu_rotation_deg=rpy, lever_arm_m=lever,
                        gps_week=week if gnss.suffix == ".txt" else None)
        if tune and name == "outage":
            # tuned on the recording a user has (the outage windows' fixes are not in it)
            from pipeline.imu.tune import STATIC_MIN_REST_S, config_toml, tune_recording

            tr = tune_recording(rec)
            cfg_path = work / f"{kit.name}.{tune}.toml"
            if tune == "static" and not tr.static_config:
                say(f"{kit.name}: no rest of {STATIC_MIN_REST_S:g} s: no configuration from the static Allan alone")
                return {}
            cfg_path.write_text(config_toml(tr, static_only=tune == "static"))
            tune_info = {"scales": tr.scales, "cv_before": tr.before, "cv_after": tr.after, "seconds": tr.seconds,
                         "runs": tr.runs, "cv_static_allan": tr.static_only, "config": cfg_path.read_text()}
            say(f"{kit.name}: tuned in {tr.seconds:.1f} s ({tr.runs} runs): {tr.scales}")
        t1 = time.perf_counter()
        res = process_recording(rec, nav, variants=variants, config_path=cfg_path)
        t2 = time.perf_counter()
        say(f"{kit.name} {name}: ingest {t1 - t0:.2f} s, process {t2 - t1:.2f} s")
        runs[name] = (nav, res)
        if name == "all":
            rec_all = rec
    nav_all, res_all = runs["all"]
    nav_out, res_out = runs["outage"]
    out = {"default_variant": None, "kfgins": {k: base.get(k) for k in ("rms_of_max_h_m", "h_rms_gnss_m", "heading_rms_deg")},
           "kfgins_attitude_vs_reference_deg": _kfgins_attitude(kit),
           "mounting_rpy_deg": [round(x, 3) for x in rpy], "lever_arm_m": lever, "variants": {}}
    summaries_all = {v.name: v for v in res_all.variants}
    for v in res_out.variants:
        if v.name == "ins_only":
            continue
        e_out = scorer.evaluate(truth, trajectory(nav_out, v.name, week), windows, lever)
        traj_all = trajectory(nav_all, v.name, week)
        e_all = scorer.evaluate(truth, traj_all, windows, lever)
        sa = summaries_all[v.name]
        hd = e_all["heading_vs_rtk_course_deg"]["all"]
        fixes = max(int(res_all.gps_fixes), 1)
        out["variants"][v.name] = {
            "rms_of_max_h_m": e_out["outage_summary"]["rms_of_max_h"],
            "max_h_per_outage_m": [w["h_max"] for w in e_out["outages"]],
            "h_rms_gnss_m": e_all["outside_settled"]["h_rms"],
            "heading_rms_deg": hd["rms"],
            "heading_mean_deg": hd["mean"],
            "rejected_fraction": round(sa.fixes_rejected / fixes, 4),
            "fixes_rejected": int(sa.fixes_rejected),
            "fixes": int(res_all.gps_fixes),
            "nis_mean": None if not sa.gps_pos_nis_count else round(sa.gps_pos_nis_mean, 3),
            "nis_consistent": sa.nis_consistent,
            "attitude_vs_reference_deg": attitude_vs_reference(kit, traj_all, truth, windows),
        }
    if tune_info is not None:
        out["tune"] = tune_info
    out["default_variant"] = _default_variant(rec_all)
    out["estimated"] = _estimated(nav_all, out["default_variant"])
    return out


#: Attitude against a kit's reference attitude (``reference_att.csv``): epochs with the
#: reference height this far above its lowest (airborne) and this far from an outage window.
AIRBORNE_HEIGHT_M = 10.0
ATT_SETTLE_S = 10.0


def attitude_vs_reference(kit: Path, traj: dict, truth: dict, windows: list) -> dict | None:
    """Roll, pitch and yaw of a trajectory minus the kit's reference attitude
    (``reference_att.csv``: ``t_gps_s,roll_deg,pitch_deg,yaw_deg``), RMS and mean in deg over
    the airborne epochs (reference height more than :data:`AIRBORNE_HEIGHT_M` above its
    lowest) outside the outage windows (and :data:`ATT_SETTLE_S` after each), as the kit's
    KF-GINS ``attitude_vs_reference`` figures. None when the kit has no reference attitude
    (course-based heading means nothing on an aircraft in wind)."""
    path = kit / "reference_att.csv"
    if not path.is_file():
        return None
    a = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    t = a[:, 0]
    h = np.interp(t, truth["t"], truth["h"])
    keep = h > np.min(truth["h"]) + AIRBORNE_HEIGHT_M
    for w in windows:
        keep &= ~((t > w["start"]) & (t < w["end"] + ATT_SETTLE_S))
    keep &= (t >= traj["t"][0]) & (t <= traj["t"][-1])
    if not np.any(keep):
        return None
    out = {}
    for j, name in enumerate(("roll", "pitch", "yaw")):
        mine = np.degrees(np.unwrap(np.radians(traj[name])))
        d = np.interp(t[keep], traj["t"], mine) - a[keep, 1 + j]
        d = (d + 180.0) % 360.0 - 180.0
        out[name] = {"rms": round(float(np.sqrt(np.mean(d**2))), 3), "mean": round(float(np.mean(d)), 3)}
    out["epochs"] = int(np.count_nonzero(keep))
    return out


def _kfgins_attitude(kit: Path) -> dict | None:
    p = kit / "kfgins" / "baseline_results.json"
    if not p.is_file():
        return None
    try:
        return json.loads(p.read_text())["nooutage"]["attitude_vs_reference"]["airborne_outside_windows"]
    except (KeyError, ValueError, TypeError):
        return None


def _estimated(nav: Path, variant: str) -> dict:
    """What the default processing estimated from the data (the alignment event's text,
    the platform and the noise), from the output's events."""
    from pipeline.tables.frames import read_frame

    ev = read_frame(str(nav), f"/nav/{variant}/events")
    keep = ("alignment", "rest_quality", "platform", "noise_estimate", "heading_init", "velocity_lag", "time_offset",
            "mounting")
    return {n.split("/", 1)[1]: m for n, m in zip(ev["name"].to_list(), ev["message"].to_list())
            if n.split("/", 1)[-1] in keep}


def _default_variant(recording: Path) -> str:
    """The variant ``insgps process`` runs on this recording without ``--variants``."""
    from pipeline.processing.config import default_variant
    from pipeline.processing.process import read_metadata_record

    return default_variant({"insgps.sources": read_metadata_record(recording, "insgps.sources") or {}})


def _fmt(x, nd=3):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "NO"
    return f"{x:.{nd}f}" if isinstance(x, float) else str(x)


def print_table(kits: dict) -> None:
    for name, k in kits.items():
        kf = k["kfgins"]
        print(f"\n== {name} ==  (default variant: {k['default_variant']}; KF-GINS: RMS of max H "
              f"{_fmt(kf['rms_of_max_h_m'])} m, H RMS with GNSS {_fmt(kf['h_rms_gnss_m'])} m)")
        print(f"{'variant':22s} {'rms max H m':>11s} {'x KF-GINS':>9s} {'H rms GNSS m':>12s} {'x KF-GINS':>9s} "
              f"{'hdg rms':>8s} {'hdg mean':>8s} {'rejected':>9s} {'NIS/dof':>8s} {'consistent':>10s}")
        for v, r in k["variants"].items():
            ra = (r["rms_of_max_h_m"] / kf["rms_of_max_h_m"]) if (r["rms_of_max_h_m"] is not None and kf["rms_of_max_h_m"]) else None
            rb = (r["h_rms_gnss_m"] / kf["h_rms_gnss_m"]) if (r["h_rms_gnss_m"] is not None and kf["h_rms_gnss_m"]) else None
            print(f"{v:22s} {_fmt(r['rms_of_max_h_m']):>11s} {_fmt(ra, 2):>9s} {_fmt(r['h_rms_gnss_m']):>12s} "
                  f"{_fmt(rb, 2):>9s} {_fmt(r['heading_rms_deg'], 2):>8s} {_fmt(r['heading_mean_deg'], 2):>8s} "
                  f"{100 * r['rejected_fraction']:8.1f}% {_fmt(r['nis_mean'], 2):>8s} {_fmt(r['nis_consistent']):>10s}")
        if any(r.get("attitude_vs_reference_deg") for r in k["variants"].values()):
            ka = k.get("kfgins_attitude_vs_reference_deg") or {}
            print("attitude minus the kit's reference attitude, airborne outside the windows (run with every "
                  "fix), RMS / mean deg:")
            rows = list(k["variants"].items()) + ([("KF-GINS", {"attitude_vs_reference_deg": ka})] if ka else [])
            for v, r in rows:
                att = r.get("attitude_vs_reference_deg")
                if att:
                    print(f"  {v:22s} " + "  ".join(f"{n} {att[n]['rms']:6.2f} / {att[n]['mean']:+6.2f}"
                                                     for n in ("roll", "pitch", "yaw")))
        d = k["variants"].get(k["default_variant"])
        if d is not None:
            checks = []
            if kf["rms_of_max_h_m"]:
                checks.append(("RMS of max H <= 0.5 x KF-GINS", d["rms_of_max_h_m"] is not None
                               and d["rms_of_max_h_m"] <= 0.5 * kf["rms_of_max_h_m"]))
            if kf["h_rms_gnss_m"]:
                checks.append(("H RMS with GNSS <= 1.5 x KF-GINS", d["h_rms_gnss_m"] is not None
                               and d["h_rms_gnss_m"] <= 1.5 * kf["h_rms_gnss_m"]))
            if kf.get("heading_rms_deg"):
                checks.append(("heading RMS <= KF-GINS", d["heading_rms_deg"] is not None
                               and d["heading_rms_deg"] <= kf["heading_rms_deg"]))
            ka = k.get("kfgins_attitude_vs_reference_deg")
            if ka and d.get("attitude_vs_reference_deg"):
                checks.append(("yaw RMS vs the reference attitude <= KF-GINS",
                               d["attitude_vs_reference_deg"]["yaw"]["rms"] <= ka["yaw"]["rms"]))
            checks.append(("fixes rejected <= 1 %", d["rejected_fraction"] <= 0.01))
            print("targets (default variant): " + "; ".join(f"{c}: {'met' if ok else 'NOT met'}" for c, ok in checks))
        for key, msg in (k.get("estimated") or {}).items():
            print(f"  {key}: {msg}")


def tune_checks(kits: dict) -> dict:
    """Issue targets of ``insgps tune`` per kit: the tuned default variant's RMS of max H
    beside the static-Allan-alone configuration's and KF-GINS's."""
    out = {}
    for name, k in kits.items():
        tk, sk = kits.get(name + " (tuned)"), kits.get(name + " (static Allan)")
        if name.endswith(")") or tk is None:
            continue
        v = tk["default_variant"]
        tuned = tk["variants"][v]["rms_of_max_h_m"]
        static = sk["variants"][v]["rms_of_max_h_m"] if sk else None
        kf = k["kfgins"].get("rms_of_max_h_m")
        out[name] = {"variant": v, "tuned_m": tuned, "static_allan_m": static, "default_m": k["variants"][v]["rms_of_max_h_m"],
                     "kfgins_m": kf,
                     "tuned_beats_static_allan": None if static is None else bool(tuned < static),
                     "tuned_within_half_kfgins": None if not kf else bool(tuned <= 0.5 * kf)}
    return out


def print_tune_checks(checks: dict) -> None:
    if not checks:
        return
    print("\n== insgps tune: RMS of max H in the outages, default variant (m) ==")
    print(f"{'kit':16s} {'variant':8s} {'static Allan':>12s} {'default':>8s} {'tuned':>8s} {'KF-GINS':>8s}  targets")
    for name, c in checks.items():
        t1 = ("n/a (no rest)" if c["tuned_beats_static_allan"] is None else
              "met" if c["tuned_beats_static_allan"] else "NOT met")
        t2 = "n/a" if c["tuned_within_half_kfgins"] is None else "met" if c["tuned_within_half_kfgins"] else "NOT met"
        print(f"{name:16s} {c['variant']:8s} {_fmt(c['static_allan_m']):>12s} {_fmt(c['default_m']):>8s} "
              f"{_fmt(c['tuned_m']):>8s} {_fmt(c['kfgins_m']):>8s}  tuned beats static Allan alone: {t1}; "
              f"tuned <= 0.5 x KF-GINS: {t2}")


def main(argv=None) -> int:
    from pipeline import runtime

    runtime.apply()  # tuned as an insgps process is (pipeline.runtime), before numba
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--kits", type=Path, default=DEFAULT_KITS, help="folder of kits (default ../shared/data/real)")
    ap.add_argument("--kit", action="append", help="only these kits (folder names)")
    ap.add_argument("--variants", default="all")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--keep", type=Path, help="keep the recordings in this folder")
    ap.add_argument("--tune", action="store_true",
                    help="also tune each kit (insgps tune on its recording with the outages) and score the tuned "
                         "configuration and the one from the static Allan alone beside the default")
    a = ap.parse_args(argv)
    if not a.kits.is_dir():
        raise SystemExit(f"{a.kits}: no such folder (the real-data kits)")
    scorer = _scorer(a.kits)
    dirs = [d for d in kit_dirs(a.kits) if not a.kit or d.name in a.kit]
    if not dirs:
        raise SystemExit(f"{a.kits}: no kit found")
    say = (lambda s: print(s, file=sys.stderr)) if a.json else print
    result = {}
    with tempfile.TemporaryDirectory(prefix="insgps-real-") as tmp:
        work = a.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        (work / "tuned").mkdir(exist_ok=True)
        for d in dirs:
            r = run_kit(d, scorer, a.variants, work, say)
            if not r:
                continue
            result[d.name] = r
            if a.tune:
                result[d.name + " (tuned)"] = run_kit(d, scorer, a.variants, work / "tuned", say, tune="tuned")
                static = run_kit(d, scorer, a.variants, work / "tuned", say, tune="static")
                if static:
                    result[d.name + " (static Allan)"] = static
    checks = tune_checks(result)
    if a.json:
        doc = {"kits": result}
        if checks:
            doc["tune_checks"] = checks
        print(json.dumps(doc, indent=1, default=float))
    else:
        print_table(result)
        print_tune_checks(checks)
    return 0


if __name__ == "__main__":
    sys.exit(main())
