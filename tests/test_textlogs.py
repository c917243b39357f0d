"""KF-GINS text logs, generic IMU CSV and GPS time -> UTC."""

from __future__ import annotations

import calendar

import numpy as np
import pytest

from pipeline.errors import ConfigError, InputFormatError
from pipeline.formats.textlogs import (
    gps_to_utc_ns,
    leap_seconds_at_utc,
    parse_imu_csv,
    parse_kfgins_gnss,
    parse_kfgins_imu,
    sniff_text,
    utc_ns_to_gps_week,
)

NS = 10**9


def utc(*ymdhms) -> int:
    return calendar.timegm(ymdhms + (0,) * (6 - len(ymdhms))) * NS


def test_gps_time_known_epochs():
    # GPS week 0 began 1980-01-06T00:00:00 UTC (GPS - UTC = 0 then)
    assert gps_to_utc_ns(0, 0.0) == utc(1980, 1, 6)
    # week 2200 began 2022-03-06 00:00:00 GPS = 2022-03-05T23:59:42 UTC (18 leap seconds)
    assert gps_to_utc_ns(2200, 0.0) == utc(2022, 3, 5, 23, 59, 42)
    # week 1356 (2006-01-01 leap second month): 2006-01-01 GPS-UTC 14 s, before it 13 s
    assert leap_seconds_at_utc(utc(2005, 12, 31, 23, 59, 59)) == 13
    assert leap_seconds_at_utc(utc(2006, 1, 1)) == 14
    assert leap_seconds_at_utc(utc(2026, 1, 1)) == 18
    # sub-second sow keeps its digits
    assert gps_to_utc_ns(2200, 0.015625) - gps_to_utc_ns(2200, 0.0) == 15_625_000


def test_gps_week_of_utc_round_trip():
    for week, sow in ((1500, 1234.5), (2200, 0.0), (2200, 604799.0), (2400, 300000.25)):
        t = int(gps_to_utc_ns(week, sow))
        assert utc_ns_to_gps_week(t) == week


def test_kfgins_imu_values_and_times():
    rows = ["# sow dtheta dv", "456300.000 1e-5 2e-5 -3e-5 1e-3 2e-3 0.0981",
            "456300.005 1.5e-5 2e-5 -3e-5 1e-3 2e-3 0.0981", "456300.010,0,0,0,0,0,0.0981"]
    d = parse_kfgins_imu("\n".join(rows).encode(), gps_week=2100)
    t0 = gps_to_utc_ns(2100, 456300.0)
    np.testing.assert_array_equal(d.t_ns, t0 + np.array([0, 5, 10]) * 1_000_000)
    assert d.dtheta[1, 0] == 1.5e-5 and d.dv[0, 2] == 0.0981
    np.testing.assert_allclose(d.dt_s, 0.005, atol=1e-12)
    assert d.report["gps_minus_utc_s"] == 18


def test_kfgins_errors_name_the_line():
    bad = b"456300.0 0 0 0 0 0 0\n456300.005 0 0 zero 0 0 0\n"
    with pytest.raises(InputFormatError) as e:
        parse_kfgins_imu(bad, path="imu.txt", gps_week=2100)
    assert "imu.txt, line 2" in str(e.value)
    with pytest.raises(InputFormatError, match="line 1.*columns"):
        parse_kfgins_imu(b"1 2 3\n", gps_week=2100)
    with pytest.raises(InputFormatError, match="--gps-week"):
        parse_kfgins_imu(b"456300.0 0 0 0 0 0 0\n")
    with pytest.raises(InputFormatError, match="does not increase"):
        parse_kfgins_imu(b"2 0 0 0 0 0 0\n1 0 0 0 0 0 0\n", gps_week=2100)


def test_kfgins_gnss_7_and_13_columns():
    g7 = parse_kfgins_gnss(b"100.0 30.5 114.25 20.0 0.1 0.2 0.3\n101.0 30.5 114.25 20.0 0.1 0.2 0.3\n",
                           gps_week=2200)
    c = g7.gps_columns()
    np.testing.assert_array_equal(c["sigma_enu_m"][0], [0.2, 0.1, 0.3])  # E, N, U from N, E, D
    assert np.isnan(c["vel_ned"]).all()
    g13 = parse_kfgins_gnss(b"100.0 30.5 114.25 20.0 0.1 0.2 0.3 3.0 4.0 0.0 0.1 0.1 0.1\n", gps_week=2200)
    c = g13.gps_columns()
    assert c["speed_m_s"][0] == 5.0 and c["course_deg"][0] == pytest.approx(np.degrees(np.arctan2(4, 3)))
    with pytest.raises(InputFormatError, match="line 1"):
        parse_kfgins_gnss(b"100.0 300.5 114.25 20.0 0.1 0.2 0.3\n", gps_week=2200)


def test_csv_units_rates_and_increments():
    text = b"t,gx,gy,gz,ax,ay,az\n10.00,90,0,0,0,0,1\n10.01,90,0,0,0,0,1\n10.03,0,180,0,1,0,0\n"
    d = parse_imu_csv(text, options={"time": "t", "gyro": ["gx", "gy", "gz"], "accel": ["ax", "ay", "az"],
                                     "gyro_unit": "deg/s", "accel_unit": "g"})
    np.testing.assert_array_equal(d.t_ns, [10 * NS, 10 * NS + 10_000_000, 10 * NS + 30_000_000])
    np.testing.assert_allclose(d.dt_s, [0.015, 0.01, 0.02])  # first: the median period
    np.testing.assert_allclose(d.dtheta[1], [np.pi / 2 * 0.01, 0, 0], rtol=1e-12)
    np.testing.assert_allclose(d.dtheta[2], [0, np.pi * 0.02, 0], rtol=1e-12)
    np.testing.assert_allclose(d.dv[0], [0, 0, 9.80665 * 0.015], rtol=1e-12)
    inc = parse_imu_csv(text, options={"kind": "increments", "time_base": "s"})
    assert inc.dtheta[0, 0] == 90.0 and inc.dv[0, 2] == 1.0
    ns = parse_imu_csv(b"t,a,b,c,d,e,f\n1700000000000000001,0,0,0,0,0,0\n1700000000010000001,0,0,0,0,0,0\n",
                       options={"time_base": "ns"})
    assert ns.t_ns[0] == 1700000000000000001
    sow = parse_imu_csv(b"t,a,b,c,d,e,f\n0.5,0,0,0,0,0,0\n", options={"time_base": "sow"}, gps_week=2200)
    assert sow.t_ns[0] == gps_to_utc_ns(2200, 0.5)


def test_csv_bad_options_and_rows():
    text = b"t,gx,gy,gz,ax,ay,az\n1,0,0,0,0,0,0\n2,0,0,x,0,0,0\n"
    with pytest.raises(InputFormatError, match="line 3"):
        parse_imu_csv(text)
    with pytest.raises(ConfigError, match="not in header"):
        parse_imu_csv(text, options={"time": "time"})
    with pytest.raises(ConfigError, match="gyro_unit"):
        parse_imu_csv(text, options={"gyro_unit": "rpm"})
    with pytest.raises(ConfigError, match="unknown CSV options"):
        parse_imu_csv(text, options={"colour": "red"})


def test_sniff():
    assert sniff_text(b"1 2 3\n4 5 6\n") == "numeric"
    assert sniff_text(b"# c\n1,2\n3,4\n") == "numeric"
    assert sniff_text(b"t,x\n1,2\n3,4\n") == "csv"
    assert sniff_text(b"$GPGGA,1,2*00\r\n$GPRMC*11\r\n") is None
    assert sniff_text(bytes(range(256))) is None


def test_csv_non_finite_rows_are_errors_with_line():
    with pytest.raises(InputFormatError, match="line 3"):
        parse_imu_csv(b"t,a,b,c,d,e,f\n1,0,0,0,0,0,0\ninf,0,0,0,0,0,0\n")
    with pytest.raises(InputFormatError, match="line 2"):
        parse_imu_csv(b"t,a,b,c,d,e,f\n1,nan,0,0,0,0,0\n")


@pytest.mark.parametrize("scale, kind, want", [(1.0, "rates", "g"), (9.80665, "rates", "m/s2"),
                                               (0.01, "increments", "g"), (0.0980665, "increments", "m/s2")])
def test_csv_accel_unit_from_the_values_when_the_names_are_silent(scale, kind, want):
    """Columns ``ax, ay, az`` name no unit: the specific force's median magnitude (gravity's)
    says g or m/s^2; the report says it came from the values."""
    rows = "".join(f"{10 + 0.01 * k:.2f},0,0,0,{0.02 * scale},{-0.01 * scale},{-1.0 * scale}\n" for k in range(50))
    d = parse_imu_csv(("t,gx,gy,gz,ax,ay,az\n" + rows).encode(), options={"kind": kind, "time_base": "s"})
    assert d.report["options"]["accel_unit"] == want
    assert "from the values" in d.report["options_detected"]["accel_unit"]
    g = np.linalg.norm(d.dv[1:], axis=1) / (d.dt_s[1:] if kind == "rates" else 0.01)
    np.testing.assert_allclose(g, 9.80665 * np.hypot(1.0, np.hypot(0.02, 0.01)), rtol=1e-6)


def test_csv_accel_unit_names_win_and_silent_nonsense_is_noted():
    rows = "".join(f"{10 + 0.01 * k:.2f},0,0,0,0,0,-1\n" for k in range(20))
    named = parse_imu_csv(("t,gx,gy,gz,ax_mps2,ay_mps2,az_mps2\n" + rows).encode(), options={"time_base": "s"})
    assert named.report["options"]["accel_unit"] == "m/s2"
    assert "column names" in named.report["options_detected"]["accel_unit"]
    zeros = parse_imu_csv(("t,gx,gy,gz,ax,ay,az\n" + rows.replace(",-1\n", ",0\n")).encode(),
                          options={"time_base": "s"})
    assert zeros.report["options"]["accel_unit"] == "m/s2"
    assert "neither g nor m/s^2" in zeros.report["options_detected"]["accel_unit"]


def _imu_csv(rows) -> bytes:
    return ("t,gx,gy,gz,ax,ay,az\n" + "".join(f"{t:.3f},{g},0,0,0,0,9.8\n" for t, g in rows)).encode()


def test_csv_repeated_and_out_of_order_rows_are_dropped_and_counted():
    """A logger's glitches: exact repeats of the row before (dropped, counted), a row at a
    time already seen with other values, one stamped in the future (only that row is
    dropped, not the ones after it) and one stamped in the past; the kept times increase and
    the rates are integrated over the kept rows' steps."""
    clean = [(10.0 + 0.01 * k, 0.1 * k) for k in range(300)]
    rows = []
    for k, r in enumerate(clean):
        rows.append(r)
        if k % 3 == 0:
            rows.append(r)                      # read twice
    rows.insert(50, (10.0 + 0.01 * 200, 9.0))  # stamped 1.5 s ahead
    rows.insert(120, (10.0 + 0.01 * 20, 8.0))  # stamped 0.8 s behind
    rows.insert(200, (rows[199][0], 7.0))      # the time of the row before, other values
    d = parse_imu_csv(_imu_csv(rows), options={"time_base": "s"})
    assert d.report["repeated_rows_dropped"] == 100
    assert d.report["same_time_rows_dropped"] + d.report["out_of_order_rows_dropped"] == 3
    assert np.all(np.diff(d.t_ns) > 0) and d.t_ns.size == 300
    np.testing.assert_array_equal(d.t_ns, np.round(np.array([t for t, _g in clean]) * 1e9).astype(np.int64))
    # the rows kept are the clean ones, except possibly the same-time row's twin
    assert np.count_nonzero(np.abs(d.dtheta[1:, 0] / d.dt_s[1:] - [g for _t, g in clean[1:]]) > 1e-9) <= 1
    ok = parse_imu_csv(_imu_csv(clean), options={"time_base": "s"})
    assert "repeated_rows_dropped" not in ok.report


def test_csv_many_rows_out_of_order_are_an_error_with_the_line():
    """More rows out of time order than a logger's glitch (1 %): an unsorted or mixed file,
    refused with the first such row's line."""
    rows = [(10.0 + 0.01 * k, 0.0) for k in range(100)]
    rows[40], rows[41] = rows[41], rows[40]
    rows[60], rows[61] = rows[61], rows[60]
    with pytest.raises(InputFormatError, match=r"line 4[23]: time does not increase"):
        parse_imu_csv(_imu_csv(rows), options={"time_base": "s"})
    with pytest.raises(InputFormatError, match="does not increase"):
        parse_kfgins_imu(b"2 0 0 0 0 0 0\n1 0 0 0 0 0 0\n", gps_week=2100)


def test_kfgins_gnss_repeated_epochs_are_dropped():
    row = "100.0 30.5 114.25 20.0 0.1 0.2 0.3\n"
    g = parse_kfgins_gnss((row + row + "101.0 30.5 114.25 20.0 0.1 0.2 0.3\n").encode(), gps_week=2200)
    assert g.t_ns.size == 2 and g.report["repeated_rows_dropped"] == 1


def _rates(d, k=1):
    return d.dtheta[k] / d.dt_s[k], d.dv[k] / d.dt_s[k]


def test_csv_columns_are_found_by_their_header_names_in_any_order():
    # accelerometer first: read by position, the gyro would get the specific force
    d = parse_imu_csv(b"time,ax,ay,az,gx,gy,gz\n1.00,0.1,0.2,9.8,0.01,0.02,0.03\n1.01,0.1,0.2,9.8,0.01,0.02,0.03\n")
    w, f = _rates(d)
    np.testing.assert_allclose(w, [0.01, 0.02, 0.03])
    np.testing.assert_allclose(f, [0.1, 0.2, 9.8])
    assert "from the header names" in d.report["options_detected"]["columns"]
    # camel case, and the magnetometer / temperature columns are not IMU rates
    d = parse_imu_csv(b"Time,MagX,MagY,MagZ,AccX,AccY,AccZ,Temp,GyroX,GyroY,GyroZ\n"
                      b"5.0,1,1,1,0.1,0.2,9.8,25,0.01,0.02,0.03\n5.01,1,1,1,0.1,0.2,9.8,25,0.01,0.02,0.03\n")
    w, f = _rates(d)
    np.testing.assert_allclose(w, [0.01, 0.02, 0.03])
    np.testing.assert_allclose(f, [0.1, 0.2, 9.8])
    # the options name the columns: the names are not consulted
    d = parse_imu_csv(b"time,ax,ay,az,gx,gy,gz\n1.00,0.1,0.2,9.8,0.01,0.02,0.03\n1.01,0.1,0.2,9.8,0.01,0.02,0.03\n",
                      options={"gyro": [1, 2, 3], "accel": [4, 5, 6]})
    np.testing.assert_allclose(_rates(d)[0], [0.1, 0.2, 9.8])


def test_csv_header_in_a_comment_line_euroc_and_rostopic():
    euroc = (b"#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
             b"a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]\n"
             b"1403636579758555392,-0.0991,0.1473,0.0272,8.1477,-0.3759,-2.4026\n"
             b"1403636579763555584,-0.0991,0.1403,0.0293,8.0333,-0.4086,-2.4026\n")
    assert sniff_text(euroc) == "csv"  # not KF-GINS increments (7 numeric columns)
    d = parse_imu_csv(euroc)
    assert d.t_ns.tolist() == [1403636579758555392, 1403636579763555584]  # no row taken for the header
    w, f = _rates(d)
    np.testing.assert_allclose(w, [-0.0991, 0.1403, 0.0293])
    np.testing.assert_allclose(f, [8.0333, -0.4086, -2.4026])
    det = d.report["options_detected"]
    assert "from the column names" in det["gyro_unit"] and "from the column names" in det["accel_unit"]
    ros = (b"%time,field.header.seq,field.header.stamp,field.header.frame_id,field.orientation.x,"
           b"field.orientation.y,field.orientation.z,field.orientation.w,field.angular_velocity.x,"
           b"field.angular_velocity.y,field.angular_velocity.z,field.linear_acceleration.x,"
           b"field.linear_acceleration.y,field.linear_acceleration.z\n"
           b"1600000000100000000,1,1600000000000000000,imu_link,0,0,0,1,0.01,0.02,0.03,0.1,0.2,9.8\n"
           b"1600000000110000000,2,1600000000010000000,imu_link,0,0,0,1,0.01,0.02,0.03,0.1,0.2,9.8\n")
    assert sniff_text(ros) == "csv"
    d = parse_imu_csv(ros)
    assert d.t_ns[0] == 1600000000000000000  # the message stamp, not the logger's %time
    w, f = _rates(d)
    np.testing.assert_allclose(w, [0.01, 0.02, 0.03])
    np.testing.assert_allclose(f, [0.1, 0.2, 9.8])
    # a KF-GINS file's whitespace comment stays a comment
    assert sniff_text(b"# sow gx gy gz ax ay az\n100.00 0.001 0 0 0 0 0.098\n100.01 0.001 0 0 0 0 0.098\n") == "numeric"


@pytest.mark.parametrize("text, delimiter", [
    (b"time;gx;gy;gz;ax;ay;az\n1,00;0,01;0,02;0,03;0,1;0,2;9,8\n1,01;0,01;0,02;0,03;0,1;0,2;9,8\n",
     "semicolon (decimal comma)"),
    (b"time;gx;gy;gz;ax;ay;az\n1.00;0.01;0.02;0.03;0.1;0.2;9.8\n1.01;0.01;0.02;0.03;0.1;0.2;9.8\n", "semicolon"),
    (b"time\tgx\tgy\tgz\tax\tay\taz\n1.00\t0.01\t0.02\t0.03\t0.1\t0.2\t9.8\n1.01\t0.01\t0.02\t0.03\t0.1\t0.2\t9.8\n",
     "tab"),
    (b"time gx gy gz ax ay az\n1.00 0.01 0.02 0.03 0.1 0.2 9.8\n1.01  0.01 0.02 0.03 0.1 0.2 9.8\n", "whitespace"),
])
def test_csv_delimiters(text, delimiter):
    assert sniff_text(text) == "csv"
    d = parse_imu_csv(text)
    np.testing.assert_array_equal(d.t_ns, [NS, NS + 10_000_000])
    w, f = _rates(d)
    np.testing.assert_allclose(w, [0.01, 0.02, 0.03])
    np.testing.assert_allclose(f, [0.1, 0.2, 9.8])
    assert d.report["options_detected"]["delimiter"] == delimiter


def test_csv_names_that_contradict_the_positions_are_an_error():
    # the accelerometer is named, the gyro is not: read by position, acc_x would be a gyro
    with pytest.raises(ConfigError, match="'acc_x' .* looks like accel"):
        parse_imu_csv(b"time,acc_x,acc_y,acc_z,r1,r2,r3\n1,0,0,9.8,0,0,0\n2,0,0,9.8,0,0,0\n")
