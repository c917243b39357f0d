"""u-blox UBX logs: frame sync (ours), message decoding (pyubx2), NAV-PVT fixes and
ESF-RAW / ESF-MEAS IMU samples.

Framing
    A frame is ``B5 62 class id len(u16 LE) payload ck_a ck_b`` with the 8-bit Fletcher
    checksum over class..payload (u-blox M8 Receiver Description, "UBX Checksum"). A sync
    whose frame fails the checksum (or declares a payload longer than :data:`MAX_PAYLOAD`)
    is counted and the search resumes at the byte after the sync; a frame cut by the end of
    the data is counted as truncated. Bytes outside valid frames (NMEA, comment lines,
    garbage) are counted as skipped. Valid frames are decoded by ``pyubx2.UBXReader.parse``.

Values
    NAV-PVT: UTC time from year..second + ``nano`` (valid only with ``validDate`` and
    ``validTime``), lat/lon (deg), height above the ellipsoid and MSL (mm -> m), hAcc/vAcc
    (mm -> m), NED velocity, gSpeed and sAcc (mm/s -> m/s), headMot (deg), fixType, numSV,
    pDOP. ESF-RAW (payload decoded here: 4 reserved bytes then ``data u32, sTtag u32`` blocks)
    and ESF-MEAS (``dataField``/``dataType`` from pyubx2): 24-bit two's-complement values
    with an 8-bit type; gyro types 14/13/5 (x/y/z) at 2^-12 deg/s, accelerometer types
    16/17/18 (x/y/z) at 2^-10 m/s^2, gyro temperature type 12 at 0.01 degC (u-blox M8
    interface description, ESF data types).

Sensor time
    ESF-MEAS ``timeTag`` counts ms. ESF-RAW ``sTtag`` counts 1/25.6 ms (39.0625 us): its logs
    advance 2560 per 100 ms of the message's own ms tag (first reserved word), 10 samples of
    256 each. Sensor time is mapped to UTC by the median offset between each valid NAV-PVT
    time and the latest sensor time received before it; the mapping is therefore accurate to
    about the output latency of the sensor messages (tens of ms).
"""

from __future__ import annotations

import calendar
from dataclasses import dataclass, field

import numpy as np

from pipeline.errors import InputFormatError

MAX_PAYLOAD = 8192
GYRO_TYPES = {14: 0, 13: 1, 5: 2}
ACCEL_TYPES = {16: 0, 17: 1, 18: 2}
TEMP_TYPE = 12
GYRO_LSB_DEG_PER_S = 2.0**-12
ACCEL_LSB_M_PER_S2 = 2.0**-10
TEMP_LSB_DEGC = 0.01
ESF_RAW_TICK_S = 1e-3 / 25.6
ESF_MEAS_TICK_S = 1e-3


def _fletcher(buf: np.ndarray) -> tuple[int, int]:
    """8-bit Fletcher checksum (CK_A, CK_B) of ``buf`` (uint8)."""
    n = buf.size
    b = buf.astype(np.int64)
    ck_a = int(b.sum() & 0xFF)
    ck_b = int((b * np.arange(n, 0, -1, dtype=np.int64)).sum() & 0xFF)
    return ck_a, ck_b


def scan_ubx(data: bytes) -> tuple[list[tuple[int, bytes]], dict[str, int]]:
    """Valid UBX frames of a byte stream.

    Returns
    -------
    frames : list of (offset, raw frame bytes)
    counters : dict
        ``checksum_failures``, ``length_rejects``, ``truncated``, ``bytes_skipped``.
    """
    buf = np.frombuffer(data, np.uint8)
    n = len(data)
    frames = []
    ck_fail = too_long = trunc = 0
    used = 0
    i = 0
    while True:
        j = data.find(b"\xb5\x62", i)
        if j < 0 or j + 6 > n:
            if j >= 0:
                trunc += 1
            break
        length = data[j + 4] | (data[j + 5] << 8)
        end = j + 8 + length
        if length > MAX_PAYLOAD:
            too_long += 1
            i = j + 1
            continue
        if end > n:
            trunc += 1
            i = j + 1
            continue
        a, b = _fletcher(buf[j + 2 : j + 6 + length])
        if a == data[end - 2] and b == data[end - 1]:
            frames.append((j, data[j:end]))
            used += end - j
            i = end
        else:
            ck_fail += 1
            i = j + 1
    return frames, {"checksum_failures": ck_fail, "length_rejects": too_long, "truncated": trunc,
                    "bytes_skipped": n - used}


def count_ubx_frames(data: bytes) -> int:
    """Number of checksum-valid UBX frames in ``data`` (format detection)."""
    return len(scan_ubx(data)[0])


def _s24(v: int) -> int:
    v &= 0xFFFFFF
    return v - (1 << 24) if v & 0x800000 else v


def _scale(dtype: int, raw24: int) -> float:
    v = _s24(raw24)
    if dtype in GYRO_TYPES:
        return v * GYRO_LSB_DEG_PER_S
    if dtype in ACCEL_TYPES:
        return v * ACCEL_LSB_M_PER_S2
    if dtype == TEMP_TYPE:
        return v * TEMP_LSB_DEGC
    return float(v)


@dataclass(frozen=True)
class UbxReport:
    path: str | None
    bytes_read: int
    frames_ok: int
    checksum_failures: int
    length_rejects: int
    truncated: int
    bytes_skipped: int
    decode_errors: int
    messages: dict[str, int]
    nav_pvt: int
    nav_pvt_valid_time: int
    esf_samples: int
    imu_samples: int
    time_start_ns: int | None
    time_end_ns: int | None

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class UbxData:
    """Decoded UBX log.

    Attributes
    ----------
    messages : list of (offset, identity, parsed)
        Every decoded frame (``parsed`` is the pyubx2 message; ``str(parsed)`` is pyubx2's text).
    pvt : dict of str -> (n,) ndarray
        NAV-PVT rows: ``offset, t_ns`` (-1 when not valid), ``valid_time, itow_ms, lat_deg,
        lon_deg, height_m, hmsl_m, h_acc_m, v_acc_m, vel_n_m_s, vel_e_m_s, vel_d_m_s,
        g_speed_m_s, head_mot_deg, s_acc_m_s, fix_type, gnss_fix_ok, num_sv, pdop``.
    esf : dict of str -> (m,) ndarray
        One row per sensor datum: ``msg`` (index into ``messages``), ``source`` (0 ESF-RAW,
        1 ESF-MEAS), ``tag`` (raw time tag), ``t_sensor_s``, ``data_type``, ``value`` (deg/s,
        m/s^2, degC or raw).
    report : UbxReport
    """

    messages: list
    pvt: dict[str, np.ndarray]
    esf: dict[str, np.ndarray]
    sensor_to_utc_ns: float | None
    report: UbxReport = field(repr=False)

    def imu_stream(self) -> dict | None:
        """IMU samples as increments for ``/imu/raw``, or None without gyro+accel samples.

        Each gyro epoch (x, y, z at one time tag) is paired with the accelerometer epoch of
        the same source nearest in time (within half the median gyro period); rates become
        increments over the time since the previous sample (``dtheta = omega dt``,
        ``dv = f dt``; the first sample takes the median period). Times are UTC ns through
        :attr:`sensor_to_utc_ns`.
        """
        samples = imu_epochs(self.esf)
        if samples is None or self.sensor_to_utc_ns is None:
            return None
        t_s, gyro_deg_s, acc = samples
        t_ns = np.round(t_s * 1e9 + self.sensor_to_utc_ns).astype(np.int64)
        dt = np.diff(t_s)
        med = float(np.median(dt)) if dt.size else 0.01
        dt = np.r_[med, dt]
        n = t_ns.size
        return dict(t_ns=t_ns, dtheta=np.deg2rad(gyro_deg_s) * dt[:, None], dv=acc * dt[:, None], dt_s=dt,
                    counter=np.zeros(n, np.uint32), status=np.zeros(n, np.uint32))

    def gps_stream(self) -> dict:
        """NAV-PVT epochs with a valid time for the ``/gps/*`` channels (hAcc split equally
        on north and east: sigma_e = sigma_n = hAcc / sqrt(2); vAcc as sigma_u)."""
        p = self.pvt
        ok = p["t_ns"] >= 0
        has = ok & (p["fix_type"] >= 2) & (p["fix_type"] <= 4)
        n = int(ok.sum())
        lat = np.where(has, p["lat_deg"], np.nan)[ok]
        lon = np.where(has, p["lon_deg"], np.nan)[ok]
        h = np.where(has, p["height_m"], np.nan)[ok]
        sh = p["h_acc_m"][ok] / np.sqrt(2.0)
        sv = p["v_acc_m"][ok]
        # the receiver's accuracy, never below what its carrier-phase solution can give
        # (carrSoln: 0 none, 1 float, 2 fixed; CARR_SOLN_SIGMA_FLOOR_M): some receivers
        # report centimetres in float too
        cs = p["carr_soln"][ok] if "carr_soln" in p else np.zeros(n, np.int64)
        for code, (fh, fv) in CARR_SOLN_SIGMA_FLOOR_M.items():
            m = cs == code
            sh[m] = np.maximum(sh[m], fh)
            sv[m] = np.maximum(sv[m], fv)
        return dict(
            t_ns=p["t_ns"][ok], lat_deg=lat, lon_deg=lon, height_m=h,
            sigma_enu_m=np.stack([sh, sh, sv], axis=1),
            vel_ned=np.stack([p["vel_n_m_s"][ok], p["vel_e_m_s"][ok], p["vel_d_m_s"][ok]], axis=1),
            speed_m_s=p["g_speed_m_s"][ok], course_deg=p["head_mot_deg"][ok], sigma_speed_m_s=p["s_acc_m_s"][ok],
            fix_type=p["fix_type"][ok].astype(np.uint32), num_sv=p["num_sv"][ok].astype(np.uint32),
            hdop=np.full(n, np.nan), vdop=np.full(n, np.nan), pdop=p["pdop"][ok],
            sigma_llh_m=np.stack([sh, sh, sv], axis=1),
        )


#: Floors (m, per horizontal axis and vertical) of NAV-PVT's hAcc / sqrt(2) and vAcc by
#: carrSoln: no carrier-phase solution (0) decimetres at best, float (1) decimetres, fixed
#: (2) a centimetre (the figures of pipeline.formats.ingest.GGA_QUALITY_SIGMA_M for DGPS-class code,
#: RTK float and RTK fixed).
CARR_SOLN_SIGMA_FLOOR_M = {0: (0.3, 0.6), 1: (0.1, 0.2), 2: (0.01, 0.02)}


def imu_epochs(esf: dict[str, np.ndarray]):
    """(t_sensor_s (N,), gyro deg/s (N, 3), accel m/s^2 (N, 3)) from ESF rows, or None."""
    best = None
    for source in (0, 1):
        sel = esf["source"] == source
        if not np.any(sel):
            continue
        tag, ts, typ, val = esf["tag"][sel], esf["t_sensor_s"][sel], esf["data_type"][sel], esf["value"][sel]
        epochs = {}
        for k in range(tag.size):
            ty = int(typ[k])
            if ty in GYRO_TYPES or ty in ACCEL_TYPES:
                e = epochs.setdefault(int(tag[k]), [ts[k], np.full(3, np.nan), np.full(3, np.nan)])
                if ty in GYRO_TYPES:
                    e[1][GYRO_TYPES[ty]] = val[k]
                else:
                    e[2][ACCEL_TYPES[ty]] = val[k]
        keys = sorted(epochs)
        if not keys:
            continue
        t = np.array([epochs[k][0] for k in keys])
        g = np.array([epochs[k][1] for k in keys])
        a = np.array([epochs[k][2] for k in keys])
        g_ok = np.all(np.isfinite(g), axis=1)
        a_ok = np.all(np.isfinite(a), axis=1)
        tg, gg = t[g_ok], g[g_ok]
        ta, aa = t[a_ok], a[a_ok]
        if tg.size == 0 or ta.size == 0:
            continue
        period = float(np.median(np.diff(tg))) if tg.size > 1 else 0.01
        idx = np.clip(np.searchsorted(ta, tg), 1, max(ta.size - 1, 1))
        lo = np.clip(idx - 1, 0, ta.size - 1)
        hi = np.clip(idx, 0, ta.size - 1)
        near = np.where(np.abs(ta[lo] - tg) <= np.abs(ta[hi] - tg), lo, hi)
        keep = np.abs(ta[near] - tg) <= 0.5 * period + 1e-9
        cand = (tg[keep], gg[keep], aa[near[keep]])
        if best is None or cand[0].size > best[0].size:
            best = cand
    return best


def _extract(ident: str, m, raw: bytes, off: int):
    """(NAV-PVT row or None, [(source, tag, t_sensor_s, data_type, value), ...]) of one
    decoded message; raises AttributeError/TypeError/ValueError when the payload does not fit
    its definition."""
    esf = []
    if ident == "NAV-PVT":
        if len(raw) != 8 + 92:
            raise ValueError("NAV-PVT payload is not 92 bytes")
        valid = bool(m.validDate) and bool(m.validTime)
        t_ns = -1
        if valid:
            secs = calendar.timegm((m.year, m.month, m.day, m.hour, m.min, m.second, 0, 0, 0))
            t_ns = secs * 1_000_000_000 + int(m.nano)
        itow = int.from_bytes(raw[6:10], "little")
        row = (off, t_ns, valid, itow, m.lat, m.lon, m.height * 1e-3, m.hMSL * 1e-3, m.hAcc * 1e-3,
               m.vAcc * 1e-3, m.velN * 1e-3, m.velE * 1e-3, m.velD * 1e-3, m.gSpeed * 1e-3, m.headMot,
               m.sAcc * 1e-3, m.fixType, m.gnssFixOk, m.numSV, m.pDOP, m.carrSoln)
        return row, esf
    if ident == "ESF-RAW":
        payload = raw[6:-2]
        for k in range(4, len(payload) - 7, 8):
            word = int.from_bytes(payload[k : k + 4], "little")
            tag = int.from_bytes(payload[k + 4 : k + 8], "little")
            ty = word >> 24
            esf.append((0, tag, tag * ESF_RAW_TICK_S, ty, _scale(ty, word & 0xFFFFFF)))
    elif ident == "ESF-MEAS":
        tag = int(m.timeTag)
        for k in range(1, int(m.numMeas) + 1):
            fv = getattr(m, f"dataField_{k:02d}")
            ty = int(getattr(m, f"dataType_{k:02d}"))
            esf.append((1, tag, tag * ESF_MEAS_TICK_S, ty, _scale(ty, int(fv))))
    return None, esf


def parse_ubx(data: bytes, *, path=None) -> UbxData:
    """Parse a UBX byte stream (see the module docstring).

    Raises
    ------
    InputFormatError
        No valid UBX frame at all.
    """
    from pyubx2 import VALCKSUM, UBXReader

    data = bytes(data)
    frames, ctr = scan_ubx(data)
    if not frames:
        raise InputFormatError("no valid UBX frame (sync B5 62, Fletcher checksum)", path=path, offset=0)
    messages = []
    counts: dict[str, int] = {}
    decode_errors = 0
    pvt_rows = []
    esf_rows = []
    last_tag_s = {0: None, 1: None}
    ref_pairs = []  # (utc_ns of a NAV-PVT, latest sensor time before it in s)
    for off, raw in frames:
        try:
            m = UBXReader.parse(raw, validate=VALCKSUM)
            ident = m.identity
        except Exception:  # pyubx2 raises several exception types on unknown/odd payloads
            decode_errors += 1
            continue
        try:
            pvt_row, esf_new = _extract(ident, m, raw, off)
        except (AttributeError, TypeError, ValueError, OverflowError, IndexError):
            decode_errors += 1  # payload does not fit the message definition
            continue
        messages.append((off, ident, m))
        counts[ident] = counts.get(ident, 0) + 1
        mi = len(messages) - 1
        if pvt_row is not None:
            pvt_rows.append(pvt_row)
            t_ns = pvt_row[1]
            for src in (0, 1):
                if t_ns >= 0 and last_tag_s[src] is not None:
                    ref_pairs.append((src, t_ns, last_tag_s[src]))
        for src, tag, tag_s, ty, val in esf_new:
            esf_rows.append((mi, src, tag, tag_s, ty, val))
            last_tag_s[src] = tag_s
    pvt_cols = ("offset", "t_ns", "valid_time", "itow_ms", "lat_deg", "lon_deg", "height_m", "hmsl_m", "h_acc_m",
                "v_acc_m", "vel_n_m_s", "vel_e_m_s", "vel_d_m_s", "g_speed_m_s", "head_mot_deg", "s_acc_m_s",
                "fix_type", "gnss_fix_ok", "num_sv", "pdop", "carr_soln")
    ints = {"offset", "t_ns", "itow_ms", "fix_type", "gnss_fix_ok", "num_sv", "carr_soln"}
    pvt = {}
    for j, c in enumerate(pvt_cols):
        vals = [r[j] for r in pvt_rows]
        dt = np.int64 if c in ints else (bool if c == "valid_time" else np.float64)
        pvt[c] = np.array(vals, dtype=dt).reshape(-1)
    esf_cols = ("msg", "source", "tag", "t_sensor_s", "data_type", "value")
    esf = {}
    for j, c in enumerate(esf_cols):
        vals = [r[j] for r in esf_rows]
        dt = np.float64 if c in ("t_sensor_s", "value") else np.int64
        esf[c] = np.array(vals, dtype=dt).reshape(-1)
    # sensor time -> UTC: median offset for the source the IMU samples come from
    epochs = imu_epochs(esf) if esf_rows else None
    offset_ns = None
    if epochs is not None:
        src = 0 if np.any(esf["source"] == 0) and np.isin(epochs[0], esf["t_sensor_s"][esf["source"] == 0]).all() else 1
        pairs = [t - s * 1e9 for (so, t, s) in ref_pairs if so == src]
        if pairs:
            offset_ns = float(np.median(pairs))
    t_valid = pvt["t_ns"][pvt["t_ns"] >= 0]
    report = UbxReport(
        path=None if path is None else str(path),
        bytes_read=len(data),
        frames_ok=len(frames),
        checksum_failures=ctr["checksum_failures"],
        length_rejects=ctr["length_rejects"],
        truncated=ctr["truncated"],
        bytes_skipped=ctr["bytes_skipped"],
        decode_errors=decode_errors,
        messages=dict(sorted(counts.items())),
        nav_pvt=len(pvt_rows),
        nav_pvt_valid_time=int(t_valid.size),
        esf_samples=len(esf_rows),
        imu_samples=0 if epochs is None else int(epochs[0].size),
        time_start_ns=int(t_valid.min()) if t_valid.size else None,
        time_end_ns=int(t_valid.max()) if t_valid.size else None,
    )
    return UbxData(messages=messages, pvt=pvt, esf=esf, sensor_to_utc_ns=offset_ns, report=report)


def read_ubx(path) -> UbxData:
    """Read a UBX log file (never modified) and parse it."""
    from pathlib import Path

    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise InputFormatError(f"cannot read: {e.strerror or e}", path=p) from None
    return parse_ubx(data, path=p)
