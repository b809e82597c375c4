"""Text for the readers: UTF-8 with the line of a bad byte, and rows of numbers in a vectorised parse (a
few thousand rows per numpy call, plain decimals read as integers) that still checks every row's count
and every value's range.

A reader hands over its rows (BVH motion lines, MVNX element texts); :func:`parse_rows` gives the
``[N, K]`` array, or None when any row is wrong, and the reader then walks the rows on its error
path to name the line or frame (:func:`bad_token`, :func:`implausible`).
"""
from __future__ import annotations

import warnings
from pathlib import Path
from typing import Sequence

import numpy as np

from ..parallel import thread_map
from ..take import TakeError

#: A value a reader takes from a file beyond ±this is corruption, not motion (10 km in millimetres,
#: 27,778 turns in degrees): finite but huge values overflow to inf in the maths and in the outputs.
MAX_ABS = 1e7

def read_utf8(path: str | Path) -> str:
    """The file's text (UTF-8, a byte-order mark dropped); unreadable or not UTF-8 → :class:`TakeError`
    naming the line of the first bad byte."""
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise TakeError(f"cannot read the file ({exc})", path) from None
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise TakeError(f"byte 0x{raw[exc.start]:02x} is not UTF-8 text (expected a UTF-8 or ASCII file)", path,
                        line=raw.count(b"\n", 0, exc.start) + 1) from None


#: Ends every row in the joined text: a row with one value too few or too many moves it off the last column.
_END = " inf "
#: Rows parsed per step: a few MB of text at a time, so no copy of the whole text (an hour of motion is
#: 642 MB) and no second full-size array is ever made.
CHUNK_ROWS = 2048
#: The same for :func:`parse_row_bytes`: bytes of text per step.
CHUNK_BYTES = 1 << 22
#: Bytes a row of plain decimals may hold besides digits (sign, point, blanks): anything else (an exponent,
#: ``nan``, a letter) takes the general parse.
_PLAIN = b"0123456789.-+ \t\r\n"
#: Decimal mantissas below this are exact doubles, so ``mantissa / 10**k`` is the correctly rounded value
#: ``strtod`` gives for the text.
_EXACT = 2.0**53


def parse_rows(rows: Sequence[str], per_row: int) -> np.ndarray | None:
    """``[N, per_row]`` float64 when every row holds exactly ``per_row`` numbers within ±:data:`MAX_ABS`,
    else None. Parsed :data:`CHUNK_ROWS` rows at a time into one output array (rows end with a marker,
    or their ends are located, so the count is checked per row)."""
    n = len(rows)
    out = np.empty((n, per_row))
    for s in range(0, n, CHUNK_ROWS):
        part = rows[s:s + CHUNK_ROWS]
        block = _parse_decimals(part, per_row)
        if block is None:
            block = _parse_general(part, per_row)
            if block is None:
                return None
        if not in_range(block):
            return None
        out[s:s + len(part)] = block
    return out


def _parse_general(rows: Sequence[str], per_row: int) -> np.ndarray | None:
    """Any number syntax numpy reads (``[N, per_row]`` or None): one parse of the rows joined with end markers."""
    n = len(rows)
    with warnings.catch_warnings():  # a bad token ends numpy's parser early: the size check catches it
        warnings.simplefilter("ignore")
        try:
            flat = np.fromstring(_END.join(rows) + _END, dtype=float, sep=" ")
        except ValueError:  # numpy ≥ 2.3 raises where older versions warned and stopped
            return None
    if flat.size != n * (per_row + 1):
        return None
    arr = flat.reshape(n, per_row + 1)
    if not np.all(arr[:, per_row] == np.inf):
        return None
    return arr[:, :per_row]


def parse_row_bytes(raw: bytes, n_rows: int, per_row: int, start: int = 0, stop: int | None = None
                    ) -> np.ndarray | None:
    """``[n_rows, per_row]`` float64 from the rows of ``raw[start:stop]`` (newline-separated, ``\\r\\n`` too;
    the last one may have no newline) when every one is plain decimals (the fast path's syntax) within
    ±:data:`MAX_ABS`, else None (the reader then takes its rows' path, which names a bad line).

    The text is never decoded or split into lines: blocks of about :data:`CHUNK_BYTES` that end at a
    newline go to the fast path, on up to :data:`..parallel.MAX_THREADS` threads (numpy's comparisons and
    divisions run outside the GIL; a one-hour BVH on 2 cores: 6.0 → 3.4 s), each into its own rows.
    """
    stop = len(raw) if stop is None else stop
    bounds = []
    while start < stop:
        end = raw.find(b"\n", min(start + CHUNK_BYTES, stop - 1), stop) + 1 or stop
        bounds.append((start, end))
        start = end
    counts = [raw.count(b"\n", s, e) + (raw[e - 1] != 10) for s, e in bounds]
    first = np.concatenate(([0], np.cumsum(counts, dtype=np.int64)))
    if first[-1] != n_rows:
        return None
    out = np.empty((n_rows, per_row))

    def block(i: int) -> bool:
        s, e = bounds[i]
        part = raw[s:e] if raw[e - 1] == 10 else raw[s:e] + b"\n"
        got = _decimals(part, counts[i], per_row, out=out[first[i]:])
        return got is not None and in_range(got)

    return out if all(thread_map(block, range(len(bounds)))) else None


def _parse_decimals(rows: Sequence[str], per_row: int) -> np.ndarray | None:
    """The fast path for rows (:func:`_decimals`), or None to take :func:`_parse_general`."""
    if not rows:
        return None
    try:
        raw = ("\n".join(rows) + "\n").encode("ascii")
    except UnicodeEncodeError:
        return None
    return _decimals(raw, len(rows), per_row)


def _decimals(raw: bytes, n: int | None, per_row: int, out: np.ndarray | None = None) -> np.ndarray | None:
    """The ``n`` rows of ``raw`` (each ending in a newline; None: as many as it holds), or None: every value
    a plain decimal with the same number ``k ≥ 1`` of digits after the point (what exporters write, ``%.6f``).
    ``out``: an array of ``per_row`` columns whose first rows receive the values (returned as a view of it).

    Read as integers with the points removed (numpy's integer parse is ~6× its float parse) and divided
    by ``10**k``: with mantissas below 2⁵³ that is the correctly rounded value, the float parse's exact
    bits (``-0.0`` included). Every row's count is checked from the positions of the values' ends.
    """
    n = raw.count(b"\n") if n is None else n
    if n < 1 or per_row < 1 or (out is not None and len(out) < n):
        return None
    first = raw[:256].split(None, 1)  # the first value (a longer one fails the checks below)
    k = len(first[0]) - first[0].find(b".") - 1 if first and b"." in first[0] else 0
    if k < 1:
        return None
    if raw.translate(None, _PLAIN):  # a byte that is not part of a plain decimal
        return None
    n_tok = n * per_row
    if raw.count(b".") != n_tok:
        return None
    c = np.frombuffer(raw, np.uint8)
    solid = c > 32
    ends = np.flatnonzero(solid[:-1] > solid[1:])  # the last byte of every value (the text ends with a newline)
    if ends.size != n_tok or ends[0] < k or not np.all(c[ends - k] == 46):  # the point k digits from each end
        return None
    nl = np.flatnonzero(c == 10)
    if nl.size != n or not (np.all(ends[per_row - 1::per_row] < nl) and np.all(ends[per_row::per_row] > nl[:-1])):
        return None  # some row holds more or fewer values (a row with a newline inside: the general parse)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            m = np.fromstring(raw.replace(b".", b""), dtype=np.int64, sep=" ")
        except ValueError:
            return None
    if m.size != n_tok or not (m.size and -_EXACT < m.min() and m.max() < _EXACT):
        return None
    vals = np.divide(m, 10.0**k, out=None if out is None else out[:n].reshape(-1))
    zero = np.flatnonzero(m == 0)
    if zero.size:  # "-0.000000" is -0.0, as the float parse gives: the byte before the zeros ahead of the point
        p = ends[zero] - k - 1
        while True:
            more = np.flatnonzero(c[p] == 48)
            if not more.size:
                break
            p[more] -= 1
        vals[zero[c[p] == 45]] = -0.0
    return vals.reshape(n, per_row)


def in_range(a: np.ndarray) -> bool:
    """Every value finite and within ±:data:`MAX_ABS` (NaN fails; no temporary array the size of ``a``)."""
    return a.size == 0 or bool(a.min() >= -MAX_ABS and a.max() <= MAX_ABS)


def bad_token(tokens: Sequence[str]) -> str | None:
    """The first token that is not a plain number (``float()`` alone would take ``1_000`` and ``١``)."""
    for t in tokens:
        try:
            float(t)
        except ValueError:
            return t
        if not t.isascii() or "_" in t:
            return t
    return None


def implausible(values: np.ndarray) -> int | None:
    """Index of the first value that is not finite or beyond ±:data:`MAX_ABS`, or None."""
    bad = ~(np.abs(np.nan_to_num(values, nan=np.inf)) <= MAX_ABS)
    return int(np.argmax(bad)) if bad.any() else None


def describe(value: float) -> str:
    """What is wrong with a value :func:`implausible` found."""
    if not np.isfinite(value):
        return f"{value} (NaN or infinite; expected a finite number)"
    return f"{value:g} is implausible (expected |value| ≤ {MAX_ABS:g})"
