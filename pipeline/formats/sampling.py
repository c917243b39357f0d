"""An IMU's sample instants from a logger's stamps: polled repeats and reception jitter.

A sensor samples on its own clock, at a constant period. Many loggers do not record that
clock: they poll the sensor over a serial or I2C link and stamp each line with the time it
was read (a PC's or a microcontroller's clock), so

- a sample read twice (the logger polls faster than the sensor samples) appears twice, with
  two stamps: the walk kit's raw logger wrote 34 % of its lines so (README of
  ``../shared/data/real/walk-0827``, section 4.2);
- each stamp is the sample's instant plus a reception latency that varies from line to line
  (0-9 ms there, for a 9.95 ms period; a PC's timer or a USB frame adds more).

For a sensor that reports *rates*, the processing integrates each rate over the time since
the previous sample, so the latency's jitter goes straight into the increments: a 4 ms
jitter on gravity alone is a 0.04 m/s velocity error per sample, a random walk of some 0.4
m/s per root second at 100 Hz. This module takes the instants back from the stamps:

:func:`polled_repeats`
    A line whose every value equals the line before's is the same sample read again, when
    such lines are frequent (at least :data:`POLLED_MIN_FRACTION` of the lines: a real
    sensor's noise makes two consecutive samples identical in all six channels only rarely)
    and they come sooner than the sensor's period after the line they repeat; the first
    read is kept (the earliest stamp is the closest to the sample's instant).
:func:`sample_clock`
    Where the stamps jitter (the steps' spread above :data:`JITTER_MIN_FRACTION` of the
    period), the instants are the lower envelope of the stamps on the sample grid: the
    sample index ``k`` (missing samples counted where a step holds whole periods more), the
    stamps' offset from ``k T`` taken at its minimum over blocks of :data:`BLOCK_S` (the
    reads with the least latency) and interpolated between the blocks (which follows the
    sensor clock's drift against the logger's). The walk kit's converter did the same with
    its 5 s envelope (section 4.2, stages 1 and 2). The minimum latency that remains is a
    constant offset, the processing's IMU time offset estimate takes it out
    (:mod:`navcore.engine.timing`).
"""

from __future__ import annotations

import numpy as np

#: Repeats are a polling logger's when at least this share of the lines repeat the line
#: before, in a log of at least POLLED_MIN_ROWS lines (a few rows say nothing of a logger).
POLLED_MIN_FRACTION = 0.02
POLLED_MIN_ROWS = 100
#: Stamps jitter when the steps' spread (the 1st to 99th percentile of step / period) exceeds this.
JITTER_MIN_FRACTION = 0.05
#: Block over which the least-latency read is taken (s).
BLOCK_S = 2.0
#: A step of more than this many periods holds missing samples (counted as whole periods).
GAP_PERIODS = 1.5
#: Reads later than this above the least (99th percentile) say the stamps do not follow one
#: sample clock (a rate that changes mid-log): the stamps are then kept.
MAX_LATENCY_S = 0.25


def _mean_period(t: np.ndarray) -> float:
    """The mean step of stamps that jitter (their median is not the period: a logger that
    polls every 6.5 ms first reads a 9.95 ms sample after one poll or two)."""
    return float(t[-1] - t[0]) / (t.size - 1) if t.size > 1 else 0.0


def polled_repeats(t_ns: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, int]:
    """``(keep mask, rows dropped)``: the rows that repeat every value of the row before, when
    they are a polling logger's (module docstring), else all rows kept. A repeat is dropped
    when it comes less than one sensor period (the mean step of the other rows) after the
    first read of its sample; one that comes later is a new sample that reads the same."""
    v = np.asarray(values)
    n = v.shape[0]
    if n < POLLED_MIN_ROWS:
        return np.ones(n, bool), 0
    same = np.r_[False, np.all(v[1:] == v[:-1], axis=1)]
    if np.count_nonzero(same) < POLLED_MIN_FRACTION * n:
        return np.ones(n, bool), 0
    t = np.asarray(t_ns, np.int64)
    fresh = ~same
    period = _mean_period(t[fresh])
    first = np.maximum.accumulate(np.where(fresh, np.arange(n), 0))  # the first read of each row's sample
    drop = same & ((t - t[first]).astype(np.float64) < period)
    return ~drop, int(np.count_nonzero(drop))


def sample_clock(t_ns: np.ndarray) -> tuple[np.ndarray | None, dict]:
    """The samples' instants from jittery stamps (module docstring): ``(t_ns (N,) or None
    when the stamps do not jitter, report)``. The instants keep the order and count of the
    stamps; each lies at or before its stamp by the read's latency above the block's least.

    Missing samples: with a jitter near a period, one step cannot tell a late read from a
    lost sample; the block minima can. A lost sample raises the stamps' offset from the row
    grid by a period from there on, a late read only for its own row, so where the least
    offset of a block is whole periods above the last block's, that many samples are counted
    missing at the longest step between the two minima."""
    t = np.asarray(t_ns, np.int64)
    n = t.size
    rep: dict = {"applied": False}
    if n < 50:
        return None, rep
    d = np.diff(t).astype(np.float64)
    T0 = _mean_period(t)
    if not T0 > 0:
        return None, rep
    lo, hi = np.percentile(d / T0, [1.0, 99.0])
    rep.update(period_s=T0 * 1e-9, step_spread=float(hi - lo))
    if hi - lo <= JITTER_MIN_FRACTION:
        return None, rep
    k = np.arange(n, dtype=np.float64)
    for _ in range(3):  # the gaps change the period, the period the offsets
        T = float(t[-1] - t[0]) / k[-1]
        r = (t - t[0]).astype(np.float64) - k * T
        block = max(int(round(BLOCK_S * 1e9 / T)), 10)
        starts = np.arange(0, n, block)
        at = np.array([s + int(np.argmin(r[s:s + block])) for s in starts])
        jumps = np.round(np.diff(r[at]) / T)
        if not np.any(jumps >= 1):
            break
        add = np.zeros(n)
        for b in np.flatnonzero(jumps >= 1):
            i0, i1 = at[b], at[b + 1]
            j = i0 + int(np.argmax(d[i0:i1]))  # the longest step: the missing samples' place
            add[j + 1] += jumps[b]
        k = k + np.cumsum(add)
    T = float(t[-1] - t[0]) / k[-1]
    r = (t - t[0]).astype(np.float64) - k * T
    block = max(int(round(BLOCK_S * 1e9 / T)), 10)
    starts = np.arange(0, n, block)
    at = np.array([s + int(np.argmin(r[s:s + block])) for s in starts])
    env = np.interp(k, k[at], r[at])
    t_new = t[0] + np.round(k * T + env).astype(np.int64)
    t_new = np.minimum(t_new, t)  # a sample's instant never after its stamp
    if np.any(np.diff(t_new) <= 0):
        return None, dict(rep, reason="the envelope does not keep the samples in order")
    lat = (t - t_new).astype(np.float64) * 1e-9
    if np.percentile(lat, 99.0) > MAX_LATENCY_S:
        # not one sample clock (a rate that changes, a log pieced together): left as stamped
        return None, dict(rep, reason=f"the reads would be {np.percentile(lat, 99.0):.2f} s late (p99): not one "
                                      "sample clock")
    # the period on the sample clock: the slope of the envelope (the ends' stamps carry
    # their own latencies)
    T = T + float(np.polyfit(k[at], r[at], 1)[0]) if at.size > 1 else T
    rep.update(applied=True, period_s=T * 1e-9, missing_samples=int(round(k[-1])) - (n - 1),
               latency_above_least_s={"median": float(np.median(lat)), "p99": float(np.percentile(lat, 99.0)),
                                      "max": float(lat.max())})
    return t_new, rep
