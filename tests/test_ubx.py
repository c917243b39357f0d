"""UBX parser against gpsd's decodes (.chk) and pyubx2's expected texts."""

from __future__ import annotations

import datetime as dt
import json

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import shared_data
from pipeline.errors import InputFormatError, InsgpsError
from pipeline.formats.ubx import parse_ubx, scan_ubx

ESF = shared_data.path("gpsd-ublox-esf")
PYUBX2 = shared_data.path("pyubx2")
#: every test here reads gpsd's and pyubx2's UBX captures
pytestmark = shared_data.needs("gpsd-ublox-esf", "pyubx2")
SENSOR_NAMES = {14: "gyro_x", 13: "gyro_y", 5: "gyro_z", 16: "acc_x", 17: "acc_y", 18: "acc_z", 12: "gyro_temp"}
ESF_LOGS = shared_data.names("gpsd-ublox-esf", "*.log")


def _chk(name):
    return [json.loads(x) for x in (ESF / f"{name}.chk").read_text().splitlines() if x.startswith("{")]


@pytest.mark.parametrize("name", ["ESF", "HNR", "NAV"])
def test_pyubx2_expected_text_in_order(name):
    expected = (PYUBX2 / f"pygpsdata-{name}.expected.txt").read_text().splitlines()
    d = parse_ubx((PYUBX2 / f"pygpsdata-{name}.log").read_bytes())
    assert [str(m) for _, _, m in d.messages] == expected
    assert d.report.checksum_failures == 0


def test_badck2_counts_two_bad_checksums():
    d = parse_ubx((PYUBX2 / "pygpsdata-BADCK2.log").read_bytes())
    assert d.report.checksum_failures == 2
    # the other frames are the NAV set's, byte for byte
    nav = {raw for _, raw in scan_ubx((PYUBX2 / "pygpsdata-NAV.log").read_bytes())[0]}
    assert all(raw in nav for _, raw in scan_ubx((PYUBX2 / "pygpsdata-BADCK2.log").read_bytes())[0])


def test_mixed_stream_skips_nmea_and_counts_bad_frame():
    d = parse_ubx((PYUBX2 / "pygpsdata-MIXED3BADCK.log").read_bytes())
    assert d.report.checksum_failures >= 1 and d.report.bytes_skipped > 0


@pytest.mark.parametrize("name", ESF_LOGS)
def test_esf_values_equal_gpsd_imu_reports(name):
    d = parse_ubx((ESF / name).read_bytes())
    chk = _chk(name)
    e = d.esf
    for src, msg in ((0, "UBX-ESF-RAW"), (1, "UBX-ESF-MEAS")):
        sel = e["source"] == src
        ours: dict = {}
        for tag, ty, v, mi in zip(e["tag"][sel], e["data_type"][sel], e["value"][sel], e["msg"][sel]):
            if int(ty) in SENSOR_NAMES:
                ours.setdefault((int(tag), int(mi)), {})[SENSOR_NAMES[int(ty)]] = v
        by_key = {}
        for (tag, _), vals in ours.items():
            by_key.setdefault((tag, frozenset(vals)), vals)
        # gpsd repeats ESF-RAW epochs and reorders ESF-MEAS in its output: compare as sets
        theirs = {}
        for c in chk:
            if c.get("msg") == msg:
                vals = {k: x for k, x in c.items() if k in SENSOR_NAMES.values()}
                if vals:
                    theirs.setdefault((c["timeTag"], frozenset(vals)), vals)
        assert set(by_key) == set(theirs)
        for key, vals in theirs.items():
            for k, x in vals.items():
                tol = 0.005 if k == "gyro_temp" else 0.5e-5  # gpsd prints 2 / 5 decimals
                assert abs(by_key[key][k] - x) <= tol * (1 + 1e-4), (key, k)


def test_first_esf_raw_sample_matches_readme():
    d = parse_ubx((ESF / "ublox-neo-m8u.log").read_bytes())
    e = d.esf
    first = e["tag"][e["source"] == 0][0]
    sel = (e["source"] == 0) & (e["tag"] == first)
    vals = {SENSOR_NAMES[int(t)]: v for t, v in zip(e["data_type"][sel], e["value"][sel]) if int(t) in SENSOR_NAMES}
    np.testing.assert_allclose([vals["acc_x"], vals["acc_y"], vals["acc_z"]], [0.02539, 0.22656, 10.0332], atol=0.5e-5)
    np.testing.assert_allclose([vals["gyro_x"], vals["gyro_y"], vals["gyro_z"]], [-0.16016, -0.66333, 0.06079],
                               atol=0.5e-5)


def _hnr_by_second(d) -> dict[int, list[dict]]:
    """HNR-PVT solutions by UTC second (ms of its start): gpsd reports them as TPV too and
    labels them with the whole second."""
    import calendar

    out = {}
    for _, ident, m in d.messages:
        if ident == "HNR-PVT":
            t = calendar.timegm((m.year, m.month, m.day, m.hour, m.min, m.second, 0, 0, 0)) * 1000
            out.setdefault(t, []).append({"lat": m.lat, "lon": m.lon, "altHAE": m.height * 1e-3,
                                            "altMSL": m.hMSL * 1e-3, "speed": m.gSpeed * 1e-3,
                                            "track": m.headMot})
    return out


@pytest.mark.parametrize("name", ESF_LOGS)
def test_nav_pvt_equals_gpsd_tpv(name):
    d = parse_ubx((ESF / name).read_bytes())
    p = d.pvt
    hnr = _hnr_by_second(d)
    ms = np.where(p["t_ns"] >= 0, np.round(p["t_ns"] / 1e6), -1).astype(np.int64)
    n = 0
    fields = (("lat", "lat_deg", 0.5e-9), ("lon", "lon_deg", 0.5e-9), ("altHAE", "height_m", 0.5e-4),
              ("altMSL", "hmsl_m", 0.5e-4), ("speed", "g_speed_m_s", 0.5e-3), ("track", "head_mot_deg", 0.5e-4))
    for c in _chk(name):
        if c["class"] != "TPV" or "time" not in c:
            continue
        t_ms = round(dt.datetime.fromisoformat(c["time"].replace("Z", "+00:00")).timestamp() * 1000)
        j = np.flatnonzero(ms == t_ms)
        if j.size == 0:
            continue  # a TPV from HNR-PVT alone
        j = j[0]
        ours = {key: p[col][j] for key, col, _ in fields}
        ok = all(abs(c[k] - ours[k]) <= tol * (1 + 1e-4) for k, _, tol in fields if k in c)
        for alt in ([] if ok else hnr.get(t_ms, [])):  # gpsd reported an HNR solution
            ok = ok or all(abs(c[k] - alt[k]) <= tol * (1 + 1e-4) for k, _, tol in fields if k in c)
        assert ok, (name, c["time"])
        n += sum(k in c for k, _, _ in fields)
    assert n >= 6


def test_imu_stream_increments_are_rates_times_dt():
    d = parse_ubx((ESF / "ublox-neo-m8u.log").read_bytes())
    s = d.imu_stream()
    assert s is not None and s["t_ns"].size == 290  # 29 ESF-RAW x 10 epochs
    assert np.all(np.diff(s["t_ns"]) > 0)
    np.testing.assert_allclose(np.median(s["dt_s"]), 0.01, rtol=0.01)  # 100 Hz
    # static receiver: specific force ~ g, increments = f * dt
    f = s["dv"] / s["dt_s"][:, None]
    assert abs(np.median(np.linalg.norm(f, axis=1)) - 9.81) < 0.3
    # times land between the NAV-PVT epochs around them
    t_pvt = d.pvt["t_ns"][d.pvt["t_ns"] >= 0]
    assert t_pvt.min() - 2e9 < s["t_ns"][0] < t_pvt.max() + 2e9


def test_truncated_and_garbage():
    data = (PYUBX2 / "pygpsdata-NAV.log").read_bytes()
    full = parse_ubx(data).report.frames_ok
    last_off, last = scan_ubx(data)[0][-1]
    for cut in range(last_off + 6, last_off + len(last)):  # inside the last frame
        d = parse_ubx(b"\x00\xb5junk" + data[:cut])
        assert d.report.truncated == 1 and d.report.frames_ok == full - 1
    with pytest.raises(InputFormatError, match="no valid UBX frame"):
        parse_ubx(data[:7])
    with pytest.raises(InputFormatError):
        parse_ubx(b"\xb5\x62\x01\x07\xff\xff" + b"\x00" * 100, path="x.ubx")


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_any_bytes_give_a_result_or_our_error(blob):
    frame = (PYUBX2 / "pygpsdata-ESF.log").read_bytes()[:40]
    try:
        parse_ubx(blob + frame[: len(blob) % 41])
    except InsgpsError:
        pass
