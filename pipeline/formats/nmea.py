"""NMEA 0183 logs: sentence framing and recovery (ours), field decoding (pynmea2).

Framing (gpsd-like)
    A sentence starts at ``$`` (or ``!``) and ends at the next CR/LF, at the next ``$``/``!``
    (run-together sentences) or at the end of the data. It is accepted only with a checksum
    ``*HH`` (two hex digits, the XOR of the characters between the start character and
    ``*``, NMEA 0183 v4.11 section 5.2.1); sentences with a missing, short or wrong checksum,
    non-printable bytes or more than :data:`MAX_SENTENCE` characters (gpsd's limit) are
    rejected and counted by reason. Bytes outside accepted sentences (binary garbage, comment
    lines, line ends excluded) are counted as skipped.

Decoding
    GGA, RMC, VTG, GSA and GST from the GP, GN, GL, GA, GB and BD talkers are decoded with
    pynmea2's sentence definitions (which field is which, :func:`field_index`); the values are
    converted here with the same arithmetic (``float``, ``deg + min / 60`` as pynmea2's
    ``dm_to_sd``; times kept to the ns), which the tests check against ``pynmea2.parse`` on the
    gpsd logs, at a tenth of the cost of its attribute access. Other well-formed sentences are
    counted by type and otherwise ignored. A decoded sentence is rejected, counted by reason
    and not decoded when it has fewer fields than the last one read
    (:data:`MIN_FIELDS`, ``too_few_fields``) or an impossible value (``out_of_range``):
    latitude above 90 degrees, longitude above 180, minutes of arc of 60 or more, a time of
    day past 23:59:60 (60 s is a leap second) or a date that does not exist. Empty or
    malformed fields (letters in numbers) only leave that value missing (NaN). Speeds
    in knots become m/s (1 kn = 1852/3600 m/s); GGA heights become ellipsoidal
    (``height = altitude above MSL + geoid separation``, both GGA fields, NMEA 0183 GGA).

Dates
    Only RMC carries a date. A GGA or GST time of day takes the date of the latest RMC;
    when it is more than 12 h before that RMC's time of day a midnight passed since (next
    day), more than 12 h after it the sentence belongs to the previous day. Sentences before
    the first RMC are dated from the first RMC the same way; with no RMC at all a ``date``
    must be given. Two-digit years are 1980-2079 (as gpsd).
"""

from __future__ import annotations

import datetime as _dt
import re
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from navcore.ins.units import KM_PER_H_TO_M_PER_S, KNOT_TO_M_PER_S

from pipeline.errors import InputFormatError

MAX_SENTENCE = 102  # gpsd's NMEA_MAX: longest sentence it frames, start char to checksum
TALKERS = ("GP", "GN", "GL", "GA", "GB", "BD")
DECODED_TYPES = ("GGA", "RMC", "VTG", "GSA", "GST")
DAY_NS = 86_400 * 1_000_000_000
HALF_DAY_NS = DAY_NS // 2
# fields (after the address) up to the last one decoded, per pynmea2's field lists: GGA to
# the geoid separation, RMC to the date, VTG to the speed in km/h, GSA to VDOP, GST to the
# altitude sigma. Later fields (NMEA 2.3/4.1 additions) may be absent.
MIN_FIELDS = {"GGA": 11, "RMC": 9, "VTG": 7, "GSA": 17, "GST": 8}
# rejection reasons given after framing, to a sentence already counted as seen
DECODE_REASONS = ("too_few_fields", "out_of_range", "decode_error")

_CANDIDATE = re.compile(rb"[$!][^\r\n$!]*")
# the candidates that hold a '*' (only those can be sentences), and those without one that end
# at a line end ("missing_checksum"); the others without one are "truncated". Matching only
# these keeps framing linear and in C for any input ('$' * 200 MB: no Python per byte).
_STARRED = re.compile(rb"[$!](?:(?P<s>[^\r\n$!*]*\*[^\r\n$!]*)|[^\r\n$!*]*(?=[\r\n]))")
_PRINTABLE = re.compile(rb"[\x20-\x7e]*")
_HEX2 = re.compile(rb"[0-9A-Fa-f]{2}")


@dataclass(frozen=True)
class NmeaReport:
    """Integrity counters of one NMEA log."""

    path: str | None
    bytes_read: int
    bytes_skipped: int
    sentences_seen: int
    accepted: int
    accepted_by_type: dict[str, int]
    rejected: int
    rejected_by_reason: dict[str, int]
    ignored_by_type: dict[str, int]
    fixes: int
    no_fix_epochs: int
    date_source: str
    time_start_ns: int | None
    time_end_ns: int | None
    n_gaps: int
    max_gap_s: float

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class NmeaData:
    """Decoded NMEA log.

    Attributes
    ----------
    sentences : SentenceList of (offset, text)
        Every accepted sentence (checksum included, line end excluded) with its byte offset.
    gga, rmc, vtg, gsa, gst : dict of str -> (n,) ndarray
        One row per accepted sentence of that type (see :func:`parse_nmea` for the columns);
        ``t_ns`` is int64 UTC ns (-1 where the sentence has no time), missing floats NaN.
    fixes : dict of str -> (N,) ndarray
        One row per GGA epoch with a position fix (quality > 0), merged with the RMC/VTG
        velocity, GSA DOPs/fix type and GST sigmas of the same epoch: ``t_ns``, ``lat_deg``,
        ``lon_deg``, ``height_m`` (ellipsoidal), ``alt_msl_m``, ``geoid_sep_m``,
        ``quality``, ``num_sv``, ``hdop``, ``pdop``, ``vdop``, ``fix_type``, ``sigma_lat_m``,
        ``sigma_lon_m``, ``sigma_alt_m``, ``speed_m_s``, ``track_deg``, ``vel_n_m_s``,
        ``vel_e_m_s``.
    report : NmeaReport
    """

    sentences: "SentenceList"
    gga: dict[str, np.ndarray]
    rmc: dict[str, np.ndarray]
    vtg: dict[str, np.ndarray]
    gsa: dict[str, np.ndarray]
    gst: dict[str, np.ndarray]
    fixes: dict[str, np.ndarray]
    report: NmeaReport = field(repr=False)


# ---------------------------------------------------------------------------------- framing
class SentenceList(Sequence):
    """The sentences of a log as ``(offset, text)`` pairs, kept as two integer arrays (byte
    offset and length) over the log's bytes: 16 bytes per sentence instead of a tuple, an
    int and a str (about 200 bytes); each text is decoded when it is read. Compares equal to
    the list of its pairs."""

    def __init__(self, data: bytes, starts=None, lengths=None) -> None:
        from array import array

        self._data = data
        self._starts = array("q") if starts is None else starts
        self._lengths = array("q") if lengths is None else lengths

    def append_span(self, start: int, length: int) -> None:
        self._starts.append(start)
        self._lengths.append(length)

    def __len__(self) -> int:
        return len(self._starts)

    def __getitem__(self, k):
        if isinstance(k, slice):
            return [self[i] for i in range(*k.indices(len(self)))]
        s = self._starts[k]
        return s, self._data[s : s + self._lengths[k]].decode("ascii")

    def __iter__(self):
        data = self._data
        for s, n in zip(self._starts, self._lengths):
            yield s, data[s : s + n].decode("ascii")

    def __eq__(self, other) -> bool:
        return list(self) == list(other)

    def __repr__(self) -> str:
        return f"SentenceList({len(self)} sentences)"


def nmea_checksum(body: bytes) -> int:
    """XOR of the bytes of ``body`` (the characters between ``$`` and ``*``)."""
    c = 0
    for b in body:
        c ^= b
    return c


def frame_sentences(data: bytes) -> tuple[SentenceList, dict[str, int], int]:
    """Split a byte stream into checksum-valid sentences.

    Returns
    -------
    sentences : SentenceList of (offset, text)
        Accepted sentences, ``text`` from the start character through ``*HH``.
    rejected : dict of reason -> count
        ``missing_checksum``, ``short_checksum``, ``bad_checksum``, ``non_printable``,
        ``too_long``, ``truncated`` (cut by the next start character or the end of data).
    skipped : int
        Bytes not in an accepted sentence, CR/LF excluded.
    """
    data = bytes(data)
    out = SentenceList(data)
    rejected: dict[str, int] = {}
    used = 0
    n_eol = data.count(b"\r") + data.count(b"\n")
    # prefix XOR: the checksum of data[a:b] is px[b] ^ px[a]
    px = np.zeros(len(data) + 1, np.uint8)
    np.bitwise_xor.accumulate(np.frombuffer(data, np.uint8), out=px[1:])
    px = px.tobytes()  # fast scalar indexing
    n = len(data)
    hexval = {f"{v:02X}".encode(): v for v in range(256)}
    hexval.update({f"{v:02x}".encode(): v for v in range(256)})
    n_starts = data.count(b"$") + data.count(b"!")
    n_starred = 0
    missing = 0
    for m in _STARRED.finditer(data):
        if m.start("s") < 0:  # no '*' before the line end
            missing += 1
            continue
        n_starred += 1
        s, e = m.span()
        cand = m.group()
        cut = e >= n or data[e] in b"$!"
        star = cand.rfind(b"*")
        reason = None
        if True:
            tail = cand[star + 1 : star + 3]
            if not _PRINTABLE.fullmatch(cand, 1, star):
                reason = "non_printable"
            elif tail not in hexval:
                reason = "truncated" if (cut and len(cand) - star - 1 < 2) else "short_checksum"
            elif star + 3 > MAX_SENTENCE + 1:
                reason = "too_long"
            elif hexval[tail] != px[s + star] ^ px[s + 1]:
                reason = "bad_checksum"
            else:
                out.append_span(s, star + 3)
                used += star + 3
        if reason is not None:
            rejected[reason] = rejected.get(reason, 0) + 1
    if n_starts > n_starred:
        for reason, k in (("missing_checksum", missing), ("truncated", n_starts - n_starred - missing)):
            if k:
                rejected[reason] = rejected.get(reason, 0) + k
    skipped = n - used - n_eol
    return out, rejected, skipped


# ---------------------------------------------------------------------------------- fields
def field_index() -> dict[str, dict[str, int]]:
    """Field positions of the decoded sentence types, from pynmea2's sentence definitions
    (``TalkerSentence.sentence_types[TYPE].fields``: description, attribute name, type)."""
    from pynmea2 import TalkerSentence

    return {k: {f[1]: i for i, f in enumerate(TalkerSentence.sentence_types[k].fields)} for k in DECODED_TYPES}


class _OutOfRange(ValueError):
    """A well-formed field with an impossible value (the sentence is rejected)."""


def _num(v: str) -> float:
    """Float of a field, NaN when empty or malformed."""
    if not v:
        return float("nan")
    try:
        return float(v)
    except ValueError:
        return float("nan")


def _int(v: str) -> int:
    try:
        return int(v)
    except ValueError:
        return 0


def _dm(v: str, hemi: str, hemis: str) -> float:
    """Signed degrees of a ``(d)ddmm.mmmm`` field: ``float(d) + float(mm.mmmm) / 60``, the
    degrees being every digit before the two minute digits (as pynmea2's ``dm_to_sd``);
    NaN when empty, malformed or without a valid hemisphere letter.

    Raises
    ------
    _OutOfRange
        Minutes of 60 or more, or more than 90 degrees (``hemis`` ``"NS"``) / 180 degrees
        (``"EW"``) (NMEA 0183 v4.11 section 6.1.3, latitude ``llll.ll``, longitude
        ``yyyyy.yy``).
    """
    if not v or not hemi or hemi not in hemis:
        return float("nan")
    dot = v.find(".")
    k = (len(v) if dot < 0 else dot) - 2
    if k < 1 or not v[:k].isdigit():
        return float("nan")
    try:
        minutes = float(v[k:])
    except ValueError:
        return float("nan")
    if not minutes >= 0.0:  # NaN or a sign
        return float("nan")
    deg = float(v[:k]) + minutes / 60.0
    if minutes >= 60.0 or deg > (90.0 if hemis == "NS" else 180.0):
        raise _OutOfRange(v)
    return -deg if hemi in "SW" else deg


def _tod_ns(raw: str) -> int | None:
    """Time of day ``hhmmss[.sss]`` in ns (parsed here to keep every digit); None when empty
    or malformed; :class:`_OutOfRange` past 23:59:60 (second 60: a leap second)."""
    if len(raw) < 6 or not raw[:6].isdigit() or (len(raw) > 6 and (raw[6] != "." or not raw[7:].isdigit())):
        return None
    if len(raw) > 16:
        return None
    hh, mm, ss = int(raw[0:2]), int(raw[2:4]), int(raw[4:6])
    if hh > 23 or mm > 59 or ss > 60:
        raise _OutOfRange(raw)
    frac = raw[7:]
    return ((hh * 60 + mm) * 60 + ss) * 1_000_000_000 + (int(frac.ljust(9, "0")) if frac else 0)


_DATE = re.compile(r"(\d{2})(\d{2})(\d{2})")


def _date_ns(ddmmyy: str) -> int | None:
    """UTC ns of 00:00 of an RMC date ``ddmmyy`` (two-digit years 1980-2079); None when empty
    or malformed; :class:`_OutOfRange` when no such day (e.g. ``310226``)."""
    m = _DATE.fullmatch(ddmmyy or "")
    if not m:
        return None
    d, mo, y = (int(g) for g in m.groups())
    y += 1900 if y >= 80 else 2000
    try:
        day = _dt.date(y, mo, d)
    except ValueError:
        raise _OutOfRange(ddmmyy) from None
    return (day - _dt.date(1970, 1, 1)).days * DAY_NS


# ---------------------------------------------------------------------------------- parser
def parse_nmea(
    data: bytes,
    *,
    path=None,
    date: _dt.date | str | None = None,
) -> NmeaData:
    """Parse an NMEA 0183 byte stream.

    Parameters
    ----------
    data : bytes
        The log as captured.
    path : path, optional
        For error messages and the report.
    date : datetime.date or ``YYYY-MM-DD``, optional
        UTC date of the first sentence, used only when the log has no RMC.

    Returns
    -------
    NmeaData
        Columns of ``gga``: ``t_ns, offset, lat_deg, lon_deg, alt_msl_m, geoid_sep_m,
        height_m, quality, num_sv, hdop``; ``rmc``: ``t_ns, offset, valid, lat_deg, lon_deg,
        speed_m_s, track_deg``; ``vtg``: ``t_ns, offset, speed_m_s, track_deg``; ``gsa``:
        ``t_ns, offset, fix_type, pdop, hdop, vdop``; ``gst``: ``t_ns, offset, rms_m,
        sigma_lat_m, sigma_lon_m, sigma_alt_m``. VTG and GSA carry no time: they get the time
        of the latest timed sentence.

    Raises
    ------
    InputFormatError
        No accepted sentence at all; or GGA/GST times but no date (no RMC, no ``date``).
    """
    index = field_index()
    width = {k: len(v) for k, v in index.items()}
    dates: dict[str, int | None] = {}
    if isinstance(date, str):
        try:
            date = _dt.date.fromisoformat(date)
        except ValueError:
            raise InputFormatError(f"invalid --date {date!r} (expected YYYY-MM-DD)", path=path) from None
    data = bytes(data)
    sentences, rejected, skipped = frame_sentences(data)
    if not sentences:
        raise InputFormatError(
            "no NMEA sentence with a valid checksum" + (f" (rejected: {rejected})" if rejected else ""),
            path=path,
            offset=0,
        )
    accepted_by_type: dict[str, int] = {}
    ignored: dict[str, int] = {}
    rows = {k: [] for k in DECODED_TYPES}
    # (kind, row index) of sentences needing a date: resolved after the pass
    last_tod: int | None = None  # time of day of the latest timed sentence (for VTG/GSA)
    cur_day: int | None = None  # ns of 00:00 of the current date
    cur_rmc_tod: int | None = None
    pending: list[tuple[str, int, int]] = []  # before the first RMC: (kind, row, tod)
    accepted = SentenceList(data)
    # the sentences of one epoch repeat its time and position strings: the last value of
    # each is kept (parsing them is most of the cost of a sentence)
    last_ts, last_tod_v = None, None
    last_dm = {"NS": (None, None), "EW": (None, None)}  # (field, hemisphere), value

    def tod_of(raw):
        nonlocal last_ts, last_tod_v
        if raw != last_ts:
            last_tod_v = _tod_ns(raw)  # may raise _OutOfRange: then nothing is kept
            last_ts = raw
        return last_tod_v

    def dm_of(v, hemi, hemis):
        key, val = last_dm[hemis]
        if key != (v, hemi):
            val = _dm(v, hemi, hemis)
            last_dm[hemis] = ((v, hemi), val)
        return val

    for off, text in sentences:
        kind = text[3:6] if len(text) >= 6 else ""
        talker = text[1:3]
        if kind not in DECODED_TYPES or talker not in TALKERS:
            key = text[1:].split(",", 1)[0][:8]
            ignored[key] = ignored.get(key, 0) + 1
            accepted.append_span(off, len(text))
            continue
        d = text[7 : text.rfind("*")].split(",")
        if len(d) < MIN_FIELDS[kind]:
            rejected["too_few_fields"] = rejected.get("too_few_fields", 0) + 1
            continue
        if len(d) < width[kind]:
            d += [""] * (width[kind] - len(d))
        ix = index[kind]
        try:  # every value first: an impossible one rejects the sentence before any effect
            tod = tod_of(d[ix["timestamp"]]) if kind in ("GGA", "RMC", "GST") else None
            if kind == "RMC":
                ds = d[ix["datestamp"]]
                day = dates.get(ds, -1)
                if day == -1:
                    day = _date_ns(ds)
                    dates[ds] = day
                row = [None if tod is None or day is None else day + tod, off, d[ix["status"]] == "A",
                       dm_of(d[ix["lat"]], d[ix["lat_dir"]], "NS"), dm_of(d[ix["lon"]], d[ix["lon_dir"]], "EW"),
                       _num(d[ix["spd_over_grnd"]]) * KNOT_TO_M_PER_S, _num(d[ix["true_course"]])]
            elif kind == "GGA":
                alt, sep = _num(d[ix["altitude"]]), _num(d[ix["geo_sep"]])
                row = [None, off, dm_of(d[ix["lat"]], d[ix["lat_dir"]], "NS"),
                       dm_of(d[ix["lon"]], d[ix["lon_dir"]], "EW"), alt, sep, alt + sep,
                       _int(d[ix["gps_qual"]]), _int(d[ix["num_sats"]]), _num(d[ix["horizontal_dil"]])]
            elif kind == "GST":
                row = [None, off, _num(d[ix["rms"]]), _num(d[ix["std_dev_latitude"]]),
                       _num(d[ix["std_dev_longitude"]]), _num(d[ix["std_dev_altitude"]])]
            elif kind == "VTG":
                kn = _num(d[ix["spd_over_grnd_kts"]])
                sp = kn * KNOT_TO_M_PER_S if kn == kn else _num(d[ix["spd_over_grnd_kmph"]]) * KM_PER_H_TO_M_PER_S
                row = [None, off, sp, _num(d[ix["true_track"]])]
            else:  # GSA
                row = [None, off, _int(d[ix["mode_fix_type"]]), _num(d[ix["pdop"]]),
                       _num(d[ix["hdop"]]), _num(d[ix["vdop"]])]
        except _OutOfRange:
            rejected["out_of_range"] = rejected.get("out_of_range", 0) + 1
            continue
        accepted.append_span(off, len(text))
        accepted_by_type[kind] = accepted_by_type.get(kind, 0) + 1
        rows[kind].append(row)
        if kind == "RMC":
            if day is not None and tod is not None:
                cur_day, cur_rmc_tod = day, tod
                for pk, pi, ptod in pending:
                    rows[pk][pi][0] = _resolve(day, tod, ptod)
                pending.clear()
        if kind in ("GGA", "GST"):
            if tod is None:
                rows[kind][-1][0] = -1
            elif cur_day is not None:
                rows[kind][-1][0] = _resolve(cur_day, cur_rmc_tod, tod)
            else:
                pending.append((kind, len(rows[kind]) - 1, tod))
        if kind in ("GGA", "RMC", "GST") and tod is not None:
            last_tod = rows[kind][-1]
        elif kind in ("VTG", "GSA"):
            rows[kind][-1][0] = ("ref", last_tod)
    date_source = "rmc" if cur_day is not None else "none"
    if pending:
        if date is None:
            raise InputFormatError(
                "NMEA log has GGA/GST times but no RMC date; give --date YYYY-MM-DD",
                path=path,
                offset=sentences[0][0],
            )
        day0 = (date - _dt.date(1970, 1, 1)).days * DAY_NS
        prev_tod = None
        for pk, pi, ptod in pending:  # roll the date forward at each midnight
            if prev_tod is not None and ptod < prev_tod - HALF_DAY_NS:
                day0 += DAY_NS
            rows[pk][pi][0] = day0 + ptod
            prev_tod = ptod
        date_source = "option"
    for k in ("VTG", "GSA"):  # times of untimed sentences: the referenced timed row's time
        for r in rows[k]:
            ref = r[0][1]
            r[0] = -1 if ref is None or ref[0] is None else int(ref[0])
    for k in ("GGA", "RMC", "GST"):
        for r in rows[k]:
            if r[0] is None:
                r[0] = -1
    cols = {
        "GGA": ("t_ns", "offset", "lat_deg", "lon_deg", "alt_msl_m", "geoid_sep_m", "height_m", "quality",
                "num_sv", "hdop"),
        "RMC": ("t_ns", "offset", "valid", "lat_deg", "lon_deg", "speed_m_s", "track_deg"),
        "VTG": ("t_ns", "offset", "speed_m_s", "track_deg"),
        "GSA": ("t_ns", "offset", "fix_type", "pdop", "hdop", "vdop"),
        "GST": ("t_ns", "offset", "rms_m", "sigma_lat_m", "sigma_lon_m", "sigma_alt_m"),
    }
    ints = {"t_ns", "offset", "quality", "num_sv", "fix_type"}
    tables = {}
    for k, names in cols.items():
        tab = {}
        for j, name in enumerate(names):
            vals = [r[j] for r in rows[k]]
            if name in ints:
                tab[name] = np.array(vals, np.int64).reshape(-1)
            elif name == "valid":
                tab[name] = np.array(vals, bool).reshape(-1)
            else:
                tab[name] = np.array(vals, np.float64).reshape(-1)
        tables[k] = tab
    fixes = _merge_epochs(tables)
    t = fixes["t_ns"]
    gaps = np.diff(t) if t.size > 1 else np.zeros(0, np.int64)
    step = np.median(gaps) if gaps.size else 0
    big = gaps > 1.5 * step if gaps.size else np.zeros(0, bool)
    report = NmeaReport(
        path=None if path is None else str(path),
        bytes_read=len(data),
        bytes_skipped=int(skipped),
        sentences_seen=len(sentences) + sum(v for k, v in rejected.items() if k not in DECODE_REASONS),
        accepted=len(accepted),
        accepted_by_type=dict(sorted(accepted_by_type.items())),
        rejected=int(sum(rejected.values())),
        rejected_by_reason=dict(sorted(rejected.items())),
        ignored_by_type=dict(sorted(ignored.items())),
        fixes=int(t.size),
        no_fix_epochs=int(np.count_nonzero(tables["GGA"]["quality"] == 0)),
        date_source=date_source,
        time_start_ns=int(t[0]) if t.size else None,
        time_end_ns=int(t[-1]) if t.size else None,
        n_gaps=int(np.count_nonzero(big)),
        max_gap_s=float(gaps.max() * 1e-9) if gaps.size else 0.0,
    )
    return NmeaData(
        sentences=accepted,
        gga=tables["GGA"],
        rmc=tables["RMC"],
        vtg=tables["VTG"],
        gsa=tables["GSA"],
        gst=tables["GST"],
        fixes=fixes,
        report=report,
    )


def _resolve(day_ns: int, ref_tod: int, tod: int) -> int:
    """UTC ns of time of day ``tod`` near a reference (``day_ns + ref_tod``): across a
    midnight when more than half a day apart."""
    t = day_ns + tod
    if tod < ref_tod - HALF_DAY_NS:
        t += DAY_NS
    elif tod > ref_tod + HALF_DAY_NS:
        t -= DAY_NS
    return t


def _lookup(t_ns: np.ndarray, keys: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``values`` of the last row whose key equals each ``t_ns`` (NaN/-1 when none)."""
    fill = np.nan if values.dtype.kind == "f" else -1
    out = np.full(t_ns.shape, fill, dtype=values.dtype)
    if keys.size == 0 or t_ns.size == 0:
        return out
    order = np.argsort(keys, kind="stable")
    k, v = keys[order], values[order]
    idx = np.searchsorted(k, t_ns, side="right") - 1
    ok = (idx >= 0) & (k[np.clip(idx, 0, None)] == t_ns)
    out[ok] = v[idx[ok]]
    return out


def _merge_epochs(tab: dict[str, dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """One row per GGA with a fix, joined by time with RMC/VTG/GSA/GST of the same epoch."""
    g = tab["GGA"]
    keep = (g["quality"] > 0) & (g["t_ns"] >= 0) & np.isfinite(g["lat_deg"]) & np.isfinite(g["lon_deg"])
    t = g["t_ns"][keep]
    order = np.argsort(t, kind="stable")
    uniq = np.ones(order.size, bool)
    ts = t[order]
    uniq[1:] = ts[1:] != ts[:-1]
    sel = np.flatnonzero(keep)[order][uniq]
    t = g["t_ns"][sel]
    out = {"t_ns": t}
    for name in ("lat_deg", "lon_deg", "height_m", "alt_msl_m", "geoid_sep_m", "quality", "num_sv", "hdop"):
        out[name] = g[name][sel]
    gsa, gst, rmc, vtg = tab["GSA"], tab["GST"], tab["RMC"], tab["VTG"]
    out["pdop"] = _lookup(t, gsa["t_ns"], gsa["pdop"])
    out["vdop"] = _lookup(t, gsa["t_ns"], gsa["vdop"])
    out["fix_type"] = _lookup(t, gsa["t_ns"], gsa["fix_type"])
    for name in ("sigma_lat_m", "sigma_lon_m", "sigma_alt_m"):
        out[name] = _lookup(t, gst["t_ns"], gst[name])
    rv = rmc["valid"]
    sp = _lookup(t, rmc["t_ns"][rv], rmc["speed_m_s"][rv])
    tr = _lookup(t, rmc["t_ns"][rv], rmc["track_deg"][rv])
    sp_v = _lookup(t, vtg["t_ns"], vtg["speed_m_s"])
    tr_v = _lookup(t, vtg["t_ns"], vtg["track_deg"])
    sp = np.where(np.isnan(sp), sp_v, sp)
    tr = np.where(np.isnan(tr), tr_v, tr)
    out["speed_m_s"] = sp
    out["track_deg"] = tr
    out["vel_n_m_s"] = sp * np.cos(np.deg2rad(tr))
    out["vel_e_m_s"] = sp * np.sin(np.deg2rad(tr))
    return out


def read_nmea(path, *, date=None) -> NmeaData:
    """Read an NMEA log file (never modified) and parse it."""
    from pathlib import Path

    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise InputFormatError(f"cannot read: {e.strerror or e}", path=p) from None
    return parse_nmea(data, path=p, date=date)
