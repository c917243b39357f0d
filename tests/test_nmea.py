"""NMEA parser: gpsd regression logs as the oracle, plus synthetic framing and date cases."""

from __future__ import annotations

import datetime as dt
import json
import re

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import shared_data
from navcore.ins.units import KNOT_TO_M_PER_S
from pipeline.errors import InputFormatError, InsgpsError
from pipeline.formats.nmea import frame_sentences, nmea_checksum, parse_nmea

DATA = shared_data.path("gpsd-nmea")
LOGS = shared_data.names("gpsd-nmea", "*.log")
#: the tests that read gpsd's NMEA captures
needs_gpsd = shared_data.needs("gpsd-nmea")
GGA_RMC = re.compile(r"^\$..(GGA|RMC),")
# gpsd prints lat/lon with 9 decimals, altHAE and track with 4, speed with 3: half a unit of the
# last printed digit (ties land either way, hence the 1e-4 slack)
PRINTED_TOL = {"lat": 0.5e-9, "lon": 0.5e-9, "altHAE": 0.5e-4, "speed": 0.5e-3, "track": 0.5e-4}


def _chk(name: str) -> list[str]:
    return (DATA / f"{name}.chk").read_text(encoding="utf-8", errors="replace").splitlines()


def _iso_ns(s: str) -> int:
    d = dt.datetime.fromisoformat(s.replace("Z", "+00:00"))
    return round(d.timestamp() * 1000) * 1_000_000


@needs_gpsd
def test_gpsd_logs_present():
    assert {"firefly-II.log", "ublox-8.log", "hp58534a.log", "nmea-rtk.log"} <= set(LOGS)


@needs_gpsd
@pytest.mark.parametrize("name", [n for n in LOGS if n != "hp58534a.log"])
def test_accepted_gga_rmc_equal_gpsd_and_values_match_tpv(name):
    chk = _chk(name)
    gpsd = {line for line in chk if GGA_RMC.match(line)}
    d = parse_nmea((DATA / name).read_bytes(), path=name)
    ours = {t for _, t in d.sentences if GGA_RMC.match(t)}
    assert ours == gpsd

    # gpsd's TPV after each echoed GGA/RMC (before the next GGA/RMC) reports that epoch
    tpv = {}
    for i, line in enumerate(chk):
        if GGA_RMC.match(line):
            for nxt in chk[i + 1 :]:
                if GGA_RMC.match(nxt):
                    break
                if '"class":"TPV"' in nxt:
                    tpv.setdefault(line, json.loads(nxt))
                    break
    text = dict(d.sentences)
    compared = 0
    for tab, fields in (
        (d.gga, {"lat": "lat_deg", "lon": "lon_deg", "altHAE": "height_m"}),
        (d.rmc, {"lat": "lat_deg", "lon": "lon_deg", "speed": "speed_m_s", "track": "track_deg"}),
    ):
        for j, off in enumerate(tab["offset"]):
            rep = tpv.get(text[int(off)])
            if rep is None:
                continue
            if "time" in rep:
                assert _iso_ns(rep["time"]) == tab["t_ns"][j]
            for key, col in fields.items():
                v = tab[col][j]
                if key in rep and np.isfinite(v):
                    assert abs(rep[key] - v) <= PRINTED_TOL[key] * (1 + 1e-4), (key, text[int(off)])
                    compared += 1
    assert compared >= 19  # polarx2 has the fewest comparable values


@needs_gpsd
def test_firefly_ggas_all_rejected_for_checksum():
    d = parse_nmea((DATA / "firefly-II.log").read_bytes())
    assert d.report.rejected_by_reason.get("bad_checksum") == 23
    assert d.report.accepted_by_type.get("GGA", 0) == 0 and d.gga["t_ns"].size == 0


@needs_gpsd
def test_hp58534a_without_checksums_is_rejected_entirely():
    with pytest.raises(InputFormatError, match="no NMEA sentence with a valid checksum"):
        parse_nmea((DATA / "hp58534a.log").read_bytes(), path="hp58534a.log")


@needs_gpsd
def test_ublox8_garbage_before_rmc_and_truncated_last_rmc():
    data = (DATA / "ublox-8.log").read_bytes()
    d = parse_nmea(data)
    first = d.sentences[0][1]
    assert first.startswith("$GNRMC,000941.00,A")
    assert d.report.rejected_by_reason == {"missing_checksum": 1}  # the cut last RMC
    assert d.report.bytes_skipped > 100  # header lines and binary garbage


# ---------------------------------------------------------------------------------- synthetic
def S(body: str) -> str:
    return f"${body}*{nmea_checksum(body.encode()):02X}"


RMC1 = S("GPRMC,235959.00,A,4807.038,N,01131.000,E,022.4,084.4,311226,,,A")
GGA1 = S("GPGGA,235959.00,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,")
GGA2 = S("GPGGA,000000.00,4807.039,N,01131.001,E,1,08,0.9,545.5,M,46.9,M,,")
RMC2 = S("GPRMC,000000.00,A,4807.039,N,01131.001,E,022.4,084.4,010127,,,A")


def test_field_values_knots_and_ellipsoidal_height():
    d = parse_nmea((RMC1 + "\r\n" + GGA1 + "\r\n").encode())
    g = d.gga
    assert g["lat_deg"][0] == pytest.approx(48 + 7.038 / 60, abs=1e-12)
    assert g["lon_deg"][0] == pytest.approx(11 + 31.0 / 60, abs=1e-12)
    assert g["height_m"][0] == pytest.approx(545.4 + 46.9, abs=1e-9)
    assert d.rmc["speed_m_s"][0] == pytest.approx(22.4 * 1852 / 3600, abs=1e-12)
    f = d.fixes
    assert f["t_ns"][0] == int(dt.datetime(2026, 12, 31, 23, 59, 59, tzinfo=dt.timezone.utc).timestamp()) * 10**9
    assert f["vel_n_m_s"][0] == pytest.approx(22.4 * 1852 / 3600 * np.cos(np.deg2rad(84.4)), abs=1e-12)
    assert f["quality"][0] == 1 and f["num_sv"][0] == 8 and f["hdop"][0] == 0.9


def test_midnight_rollover_and_gga_before_rmc():
    # GGA 00:00:00 arrives before its RMC (which carries the new date): buffered, dated later
    log = "\r\n".join([RMC1, GGA1, GGA2, RMC2]) + "\r\n"
    d = parse_nmea(log.encode())
    t = d.gga["t_ns"]
    assert t[1] - t[0] == 1_000_000_000
    # GGA before any RMC: buffered until the first RMC's date
    d2 = parse_nmea(("\r\n".join([GGA1, GGA2, RMC2]) + "\r\n").encode())
    assert d2.gga["t_ns"][1] - d2.gga["t_ns"][0] == 1_000_000_000
    assert d2.gga["t_ns"][1] == d.gga["t_ns"][1]


def test_no_rmc_needs_a_date():
    log = ("\r\n".join([GGA1, GGA2]) + "\r\n").encode()
    with pytest.raises(InputFormatError, match="--date"):
        parse_nmea(log, path="g.nmea")
    d = parse_nmea(log, date="2026-12-31")
    assert d.report.date_source == "option"
    assert d.gga["t_ns"][1] - d.gga["t_ns"][0] == 1_000_000_000  # rolled over midnight


def test_framing_rejections_by_reason():
    bad_ck = GGA1[:-2] + ("00" if GGA1[-2:] != "00" else "01")
    stream = (
        b"\x00\xff\x13garbage"
        + RMC1.encode() + GGA1.encode()  # run together, no line end
        + b"\r\n" + bad_ck.encode()
        + b"\r\n" + GGA1[:-3].encode()  # missing checksum
        + b"\r\n" + GGA1[:-1].encode() + b"\r\n"  # short checksum
        + b"$GPGGA,12\x01" + GGA1[10:].encode()  # non-printable
        + b"\r\n" + GGA2.encode()[:30]  # cut by the next sentence
        + GGA2.encode() + b"\r\n"
        + b"$" + b"A" * 120 + b"*00\r\n"  # too long
        + S("GPGSV,3,1,12").encode() + b"\r\n"  # accepted, not decoded
        + RMC2.encode()[:40]  # cut by the end of data
    )
    sentences, rejected, skipped = frame_sentences(stream)
    assert [t for _, t in sentences] == [RMC1, GGA1, GGA2, S("GPGSV,3,1,12")]
    assert rejected == {"bad_checksum": 1, "missing_checksum": 1, "short_checksum": 1, "non_printable": 1,
                        "truncated": 2, "too_long": 1}
    d = parse_nmea(stream)
    assert d.report.ignored_by_type == {"GPGSV": 1}
    assert d.report.accepted_by_type == {"GGA": 2, "RMC": 1}
    assert d.sentences[0][0] == 10  # offset of the first '$'


def _with(sentence: str, k: int, value: str) -> str:
    """``sentence`` with field ``k`` (0 = address) replaced, checksum recomputed."""
    parts = sentence[1 : sentence.index("*")].split(",")
    parts[k] = value
    return S(",".join(parts))


@pytest.mark.parametrize("bad", [
    _with(GGA1, 2, "9930.0000000"),  # latitude 99.5 deg
    _with(GGA1, 2, "9000.0060"),  # 90.0001 deg
    _with(GGA1, 2, "4860.0000"),  # 60 minutes
    _with(GGA1, 4, "18030.000"),  # longitude 180.5 deg
    _with(GGA1, 4, "01160.500"),  # 60.5 minutes
    _with(GGA1, 1, "245959.00"),  # hour 24
    _with(GGA1, 1, "236059.00"),  # minute 60
    _with(GGA1, 1, "235961.00"),  # second 61
])
def test_checksum_valid_gga_with_impossible_values_is_rejected(bad):
    d = parse_nmea(("\r\n".join([RMC1, bad, GGA2]) + "\r\n").encode())
    r = d.report
    assert r.rejected_by_reason == {"out_of_range": 1} and r.rejected == 1
    assert r.accepted_by_type == {"GGA": 1, "RMC": 1} and r.fixes == 1 and r.sentences_seen == 3
    assert r.accepted + r.rejected == r.sentences_seen
    assert d.gga["offset"].tolist() == [len(RMC1) + 2 + len(bad) + 2]  # only GGA2 decoded
    assert bad not in {t for _, t in d.sentences}


def test_edge_values_in_range_and_impossible_dates():
    # exactly 90 deg N, 180 deg W and a leap second 23:59:60 are legal
    edge = _with(_with(_with(GGA1, 2, "9000.0000"), 4, "18000.000"), 5, "W")
    edge = _with(edge, 1, "235960.00")
    d = parse_nmea(("\r\n".join([RMC1, edge]) + "\r\n").encode())
    assert d.report.rejected == 0
    assert (d.gga["lat_deg"][0], d.gga["lon_deg"][0]) == (90.0, -180.0)
    assert d.gga["t_ns"][0] - d.rmc["t_ns"][0] == 1_000_000_000
    # 31 February and month 13: the RMC is rejected (no date from it)
    for date in ("310226", "011326", "000126"):
        d = parse_nmea(("\r\n".join([_with(RMC1, 9, date), RMC2]) + "\r\n").encode())
        assert d.report.rejected_by_reason == {"out_of_range": 1}, date
        assert d.rmc["t_ns"].size == 1


def test_gga_with_too_few_fields_is_counted():
    short = S("GPGGA,235959.00,4807.038,N,01131.000")  # 4 fields of 14
    only_talker = S("GPGGA")
    d = parse_nmea(("\r\n".join([RMC1, short, only_talker, GGA2]) + "\r\n").encode())
    r = d.report
    assert r.rejected_by_reason == {"too_few_fields": 2} and r.rejected == 2
    assert r.accepted_by_type == {"GGA": 1, "RMC": 1} and r.fixes == 1
    assert r.accepted + r.rejected == r.sentences_seen == 4
    # the optional trailing fields (DGPS age, station) may be absent: still a fix
    trimmed = S("GPGGA,235959.00,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9")
    d = parse_nmea(("\r\n".join([RMC1, trimmed]) + "\r\n").encode())
    assert d.report.rejected == 0 and d.report.fixes == 1
    assert d.fixes["height_m"][0] == pytest.approx(545.4 + 46.9, abs=1e-9)


def test_no_fix_epochs_are_not_fixes():
    nofix = S("GPGGA,000001.00,,,,,0,00,99.99,,,,,,")
    d = parse_nmea(("\r\n".join([RMC2, GGA2, nofix]) + "\r\n").encode())
    assert d.report.no_fix_epochs == 1 and d.fixes["t_ns"].size == 1


def test_gst_and_gsa_join_the_epoch():
    gst = S("GPGST,235959.00,0.387,3.1,2.2,1.791,1.5,2.5,3.5")
    gsa = S("GPGSA,A,3,10,13,23,,,,,,,,,,1.8,0.9,1.5")
    d = parse_nmea(("\r\n".join([RMC1, GGA1, gsa, gst]) + "\r\n").encode())
    f = d.fixes
    assert (f["sigma_lat_m"][0], f["sigma_lon_m"][0], f["sigma_alt_m"][0]) == (1.5, 2.5, 3.5)
    assert (f["pdop"][0], f["vdop"][0], f["fix_type"][0]) == (1.8, 1.5, 3)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.one_of(st.sampled_from([RMC1, GGA1, GGA2, RMC2, "$GP", "*", "\r\n", "$GPGGA,,*"]).map(str.encode),
                          st.binary(max_size=30)), max_size=12))
def test_any_bytes_give_a_result_or_our_error(parts):
    try:
        d = parse_nmea(b"".join(parts))
    except InsgpsError:
        return
    assert d.report.accepted >= 1


@needs_gpsd
@pytest.mark.parametrize("name", [n for n in LOGS if n != "hp58534a.log"])
def test_values_equal_pynmea2_typed_attributes(name):
    """The field conversions done here give pynmea2's own values, bit for bit."""
    import pynmea2

    d = parse_nmea((DATA / name).read_bytes())
    text = dict(d.sentences)
    n = 0
    for tab, attrs in ((d.gga, (("lat_deg", "latitude"), ("lon_deg", "longitude"), ("alt_msl_m", "altitude"))),
                       (d.rmc, (("lat_deg", "latitude"), ("lon_deg", "longitude")))):
        for j, off in enumerate(tab["offset"]):
            msg = pynmea2.parse(text[int(off)])
            for col, attr in attrs:
                ours = tab[col][j]
                if np.isfinite(ours):
                    assert ours == getattr(msg, attr), (text[int(off)], attr)
                    n += 1
            if tab is d.rmc and msg.spd_over_grnd is not None:
                assert tab["speed_m_s"][j] == msg.spd_over_grnd * KNOT_TO_M_PER_S
    assert n > 0
