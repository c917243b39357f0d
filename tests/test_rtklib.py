"""RTKLIB solution files (.pos) as GNSS input."""

from __future__ import annotations

import calendar
import math

import numpy as np
import pytest

import shared_data
from pipeline.errors import InputFormatError
from pipeline.formats.ingest import detect_format, ingest_captures, load_gps
from pipeline.formats.rtklib import parse_rtklib_pos, sniff_rtklib

NS = 10**9
HEAD = ("% program   : RTKPOST ver.2.4.3 b34\n"
        "% (lat/lon/height=WGS84/ellipsoidal,Q=1:fix,2:float,3:sbas,4:dgps,5:single,6:ppp,ns=# of satellites)\n")
LLH = ("%  GPST                  latitude(deg) longitude(deg)  height(m)   Q  ns   sdn(m)   sde(m)   sdu(m)"
       "  sdne(m)  sdeu(m)  sdun(m) age(s)  ratio\n")


def _utc(*ymdhms) -> int:
    return calendar.timegm(ymdhms + (0,) * (6 - len(ymdhms))) * NS


def test_llh_rows_times_quality_and_sigmas():
    text = (HEAD + LLH +
            "2020/01/01 00:00:18.000   40.000000000 -105.000000000  1600.0000   1  20   0.0100   0.0200   0.0300"
            "   0.0000   0.0000   0.0000   0.00    9.9\n"
            "2020/01/01 00:00:19.000   40.000001000 -105.000001000  1600.5000   2  19   0.1000   0.2000   0.3000"
            "   0.0000   0.0000   0.0000   1.00    2.0\n"
            "2020/01/01 00:00:20.000   40.000002000 -105.000002000  1601.0000   5   9   0.0000   0.0000   0.0000"
            "   0.0000   0.0000   0.0000   0.00    0.0\n").encode()
    assert sniff_rtklib(text)
    assert detect_format(text, "gps") == "rtklib"
    cols, rep = parse_rtklib_pos(text)
    # GPST 00:00:18 on 2020-01-01 is 00:00:00 UTC (GPS - UTC = 18 s since 2017)
    assert cols["t_ns"].tolist() == [_utc(2020, 1, 1, 0, 0, 0), _utc(2020, 1, 1, 0, 0, 1), _utc(2020, 1, 1, 0, 0, 2)]
    np.testing.assert_allclose(cols["lat_deg"], [40.0, 40.000001, 40.000002])
    np.testing.assert_allclose(cols["height_m"], [1600.0, 1600.5, 1601.0])
    # sigma_enu_m is east, north, up: the file's sde, sdn, sdu
    np.testing.assert_allclose(cols["sigma_enu_m"][0], [0.02, 0.01, 0.03])
    np.testing.assert_allclose(cols["sigma_enu_m"][1], [0.2, 0.1, 0.3])
    # no sigmas in the file (zeros): the fix quality's, single -> autonomous GNSS (1.5 m, 3 m)
    np.testing.assert_allclose(cols["sigma_enu_m"][2], [1.5, 1.5, 3.0])
    assert cols["sigma_approximated"].tolist() == [False, False, True]
    assert cols["num_sv"].tolist() == [20, 19, 9]
    assert rep["quality_counts"] == {"fix": 1, "float": 1, "single": 1}
    assert rep["heights"] == "ellipsoidal" and rep["time_system"] == "GPST" and not rep["velocity"]
    assert np.all(np.isnan(cols["vel_ned"]))


def test_week_tow_utc_dms_and_geodetic_heights():
    wk = ("%  GPST        latitude(deg) longitude(deg)  height(m)   Q  ns   sdn(m)   sde(m)   sdu(m)\n"
          "2086 259218.000  40.0 -105.0 1600.0 1 20 0.01 0.01 0.02\n")
    cols, _ = parse_rtklib_pos(wk.encode())
    # week 2086 began on Sunday 2019-12-29: tow 3 days + 18 s is 2020-01-01 00:00:18 GPST
    assert cols["t_ns"][0] == _utc(2020, 1, 1, 0, 0, 0)
    utc = ("%  UTC                   latitude(deg) longitude(deg)  height(m)   Q  ns\n"
           "2020/01/01 00:00:00.500  40.0 -105.0 1600.0 1 20\n")
    assert parse_rtklib_pos(utc.encode())[0]["t_ns"][0] == _utc(2020, 1, 1) + NS // 2
    dms = ("% (lat/lon/height=WGS84/geodetic,Q=1:fix,2:float,3:sbas,4:dgps,5:single,6:ppp,ns=# of satellites)\n"
           "%  GPST                  latitude(d'\")   longitude(d'\")  height(m)   Q  ns   sdn(m)   sde(m)   sdu(m)\n"
           "2020/01/01 00:00:18.000   40 30 36.0000  -105 15 00.0000  1600.0000   1  20 0.01 0.01 0.02\n"
           "2020/01/01 00:00:19.000   -0 30 00.0000    0 00 36.0000  1600.0000   1  20 0.01 0.01 0.02\n")
    cols, rep = parse_rtklib_pos(dms.encode())
    np.testing.assert_allclose(cols["lat_deg"], [40.51, -0.5])
    np.testing.assert_allclose(cols["lon_deg"], [-105.25, 0.01])
    assert rep["position"] == "dms" and rep["heights"].startswith("geodetic")


def _ecef(lat_deg, lon_deg, h):
    a, f = 6378137.0, 1 / 298.257223563
    e2 = f * (2 - f)
    la, lo = math.radians(lat_deg), math.radians(lon_deg)
    n = a / math.sqrt(1 - e2 * math.sin(la) ** 2)
    return ((n + h) * math.cos(la) * math.cos(lo), (n + h) * math.cos(la) * math.sin(lo),
            (n * (1 - e2) + h) * math.sin(la))


def test_ecef_positions_velocities_and_covariances_into_ned():
    x, y, z = _ecef(0.0, 0.0, 100.0)  # at lat 0, lon 0: ECEF x is up, y east, z north
    x2, y2, z2 = _ecef(45.0, 10.0, 250.0)
    text = ("%  GPST                   x-ecef(m)      y-ecef(m)      z-ecef(m)   Q  ns   sdx(m)   sdy(m)   sdz(m)"
            "  sdxy(m)  sdyz(m)  sdzx(m) age(s)  ratio vx(m/s) vy(m/s) vz(m/s) sdvx sdvy sdvz sdvxy sdvyz sdvzx\n"
            f"2020/01/01 00:00:18.000 {x:.4f} {y:.4f} {z:.4f} 1 20 3.0 2.0 1.0 0 0 0 0 0 1.0 2.0 3.0"
            " 0.3 0.2 0.1 0 0 0\n"
            f"2020/01/01 00:00:19.000 {x2:.4f} {y2:.4f} {z2:.4f} 1 20 1.0 1.0 1.0 0 0 0 0 0 0 0 0"
            " 0.1 0.1 0.1 0 0 0\n")
    cols, rep = parse_rtklib_pos(text.encode())
    np.testing.assert_allclose(cols["lat_deg"], [0.0, 45.0], atol=1e-9)
    np.testing.assert_allclose(cols["lon_deg"], [0.0, 10.0], atol=1e-9)
    np.testing.assert_allclose(cols["height_m"], [100.0, 250.0], atol=1e-4)
    # sdx (up) 3, sdy (east) 2, sdz (north) 1 -> E, N, U = 2, 1, 3
    np.testing.assert_allclose(cols["sigma_enu_m"][0], [2.0, 1.0, 3.0], atol=1e-9)
    np.testing.assert_allclose(cols["sigma_enu_m"][1], [1.0, 1.0, 1.0], atol=1e-9)  # isotropic stays so
    # vx (up) 1, vy (east) 2, vz (north) 3 -> NED (3, 2, -1)
    np.testing.assert_allclose(cols["vel_ned"][0], [3.0, 2.0, -1.0], atol=1e-9)
    assert cols["speed_m_s"][0] == pytest.approx(math.hypot(3.0, 2.0))
    assert rep["position"] == "xyz" and rep["velocity"]


def test_bad_files_name_the_line():
    base = "%  GPST   e-baseline(m)  n-baseline(m)  u-baseline(m)   Q  ns\n2020/01/01 00:00:18.000 1 2 3 1 20\n"
    with pytest.raises(InputFormatError, match="line 1.*baseline"):
        parse_rtklib_pos(base.encode())
    bad = LLH + "2020/01/01 00:00:18.000 40.0 -105.0 1600.0 1 20 0.01 0.01 0.02 0 0 0 0 0\n" \
                "2020/01/01 00:00:19.000 40.0 abc 1600.0 1 20 0.01 0.01 0.02 0 0 0 0 0\n"
    with pytest.raises(InputFormatError, match="line 3"):
        parse_rtklib_pos(bad.encode())
    with pytest.raises(InputFormatError, match="no RTKLIB column header"):
        parse_rtklib_pos(b"% just a comment\n")
    back = LLH + "2020/01/01 00:00:19.000 40.0 -105.0 1600.0 1 20 0.01 0.01 0.02 0 0 0 0 0\n" \
                 "2020/01/01 00:00:18.000 40.0 -105.0 1600.0 1 20 0.01 0.01 0.02 0 0 0 0 0\n"
    with pytest.raises(InputFormatError, match="time does not increase"):
        parse_rtklib_pos(back.encode())  # one row out of order of two: not a logger's glitch


@shared_data.needs("real/walk-0827")
def test_the_walk_kit_pos_file_matches_its_reference(tmp_path):
    kit = shared_data.path("real", "walk-0827")
    g, rep, _src = load_gps(kit / "orig" / "gnss_1730_sf.pos")
    ref = np.loadtxt(kit / "reference.txt", comments="#")
    assert rep["solutions"] == 536 and rep["quality_counts"] == {"fix": 349, "float": 187}
    # the kit's reference is this file's rows, its times snapped by +1 ms to the 0.25 s grid
    from pipeline.formats.textlogs import gps_to_utc_ns

    np.testing.assert_array_equal(g.t_ns, gps_to_utc_ns(2381, ref[:, 0] - 0.001))
    np.testing.assert_allclose(g.lat_deg, ref[:, 1], atol=1e-9)
    np.testing.assert_allclose(g.lon_deg, ref[:, 2], atol=1e-9)
    # the file's heights are the receiver's hMSL (the kit: h_ell = hMSL - 21.387 m)
    np.testing.assert_allclose(g.height_m - 21.387, ref[:, 3], atol=2e-3)
    # NED velocity (vu turned to down); the kit's reference re-times it by 0.130 s, so compare
    # the speeds' means only
    assert abs(np.nanmean(np.hypot(g.vel_ned[:, 0], g.vel_ned[:, 1])) - np.mean(np.hypot(ref[:, 4], ref[:, 5]))) < 0.01
    assert not g.sigma_approximated.any()
    rec = ingest_captures(kit / "imu.csv", [kit / "orig" / "gnss_1730_sf.pos"], tmp_path / "w.mcap")
    assert rec["gps_stream"]["count"] == 536
