"""parse_rows (addon/core/readers/text.py): the chunked parse, its plain-decimal fast path and the checks
it keeps (every row's count, every value's range), against numpy's float parse of the same text."""
import numpy as np
import pytest

from addon.core.readers import text


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


def _rows(values: np.ndarray, fmt: str) -> list[str]:
    return [" ".join(format(x, fmt) for x in r) for r in values]


def _numpy(rows: list[str], per_row: int) -> np.ndarray:
    return np.fromstring(" ".join(rows), dtype=float, sep=" ").reshape(len(rows), per_row)


@pytest.mark.parametrize("fmt", [".1f", ".3f", ".6f", ".9f", ".4e", "g", ".17g"])
def test_values_are_the_float_parse_bit_for_bit(fmt):
    rng = np.random.default_rng(1)
    v = rng.normal(size=(3 * text.CHUNK_ROWS + 5, 9)) * 10.0 ** rng.integers(-4, 6, size=(1, 9))
    v[0, :4] = (0.0, -0.0, 1e-9, -1e-9)  # zeros of both signs, and values that print as ±0
    rows = _rows(v, fmt)
    rows[7] = "  " + rows[7].replace(" ", "\t ") + "  "  # tabs and runs of blanks
    got = text.parse_rows(rows, 9)
    assert got is not None and got.shape == (len(rows), 9) and got.flags.c_contiguous
    np.testing.assert_array_equal(_bits(got), _bits(_numpy(rows, 9)))


def test_plain_decimals_take_the_integer_path_and_others_the_general_one():
    rows = _rows(np.array([[1.5, -2.25, 0.0], [-0.0, 3.0, 4.125]]), ".6f")
    assert text._parse_decimals(rows, 3) is not None
    for bad in ([rows[0], "1e3 2.000000 3.000000"],  # an exponent
                [rows[0], "1.50 2.000000 3.000000"],  # another number of decimals
                ["0.500000000000 1.000000000000 2.000000000000", "12345.678901234567 2.000000000000 3.000000000000"]):
        assert text._parse_decimals(bad, 3) is None
        np.testing.assert_array_equal(_bits(text.parse_rows(bad, 3)), _bits(_numpy(bad, 3)))
    assert text.parse_rows([rows[0], "1.000000 2.000000 3.000000\u00a0"], 3) is None  # a non-ASCII blank, as before
    plus = [rows[0], "+1.000000 -2.000000 +0.000000"]
    np.testing.assert_array_equal(_bits(text._parse_decimals(plus, 3)), _bits(_numpy(plus, 3)))


@pytest.mark.parametrize("fmt", [".6f", ".4e"])
def test_a_row_with_a_value_moved_to_the_next_row_is_refused_in_any_chunk(fmt):
    v = np.arange(2 * text.CHUNK_ROWS + 10, dtype=float)[:, None] * np.ones((1, 6)) / 7.0
    rows = _rows(v, fmt)
    assert text.parse_rows(rows, 6) is not None
    k = text.CHUNK_ROWS + 3  # in the second chunk: the totals of the chunk still match
    a, b = rows[k].split(" "), rows[k + 1].split(" ")
    shifted = rows[:k] + [" ".join(a[:-1]), " ".join([a[-1]] + b)] + rows[k + 2:]
    assert text.parse_rows(shifted, 6) is None
    assert text.parse_rows(rows[:k] + [rows[k] + " 1.000000"] + rows[k + 1:], 6) is None


@pytest.mark.parametrize("token", ["1e308", "2e7", "nan", "inf", "-1e8", "12.34.56", "1-2", "--1.000000", "x"])
def test_bad_or_implausible_tokens_are_refused(token):
    rows = _rows(np.ones((text.CHUNK_ROWS + 4, 3)), ".6f")
    rows[text.CHUNK_ROWS + 2] = f"1.000000 {token} 1.000000"
    assert text.parse_rows(rows, 3) is None


def test_a_value_with_two_points_does_not_pass_as_its_digits():
    rows = ["1.000000 2.000000 3.000000", "1.0.00000 2.000000 3.000000"]  # the same byte count of digits
    assert text._parse_decimals(rows, 3) is None
    assert text.parse_rows(rows, 3) is None


def test_mvnx_style_rows_with_inner_newlines_take_the_general_parse():
    rows = ["1.000000 2.000000\n3.000000", "4.000000 5.000000 6.000000"]
    assert text._parse_decimals(rows, 3) is None
    np.testing.assert_array_equal(text.parse_rows(rows, 3), [[1, 2, 3], [4, 5, 6]])


def test_the_hour_file_generator_writes_rows_the_fast_path_reads(tmp_path):
    """scripts/bench/hour_file_bench.py's file (the synthetic walk here, a real take with the data): its
    rows repeat one written take, every row takes the integer path, and the frame count is exact."""
    from addon.core.readers.bvh import parse_bvh
    from scripts.bench.hour_file_bench import make_hour_file

    path = make_hour_file(tmp_path / "long.bvh", frames=7001, data=None)
    lines = path.read_text().splitlines()
    first = lines.index("MOTION") + 3
    rows = lines[first:]
    assert len(rows) == 7001 and lines[first - 2] == "Frames: 7001"
    per_row = len(rows[0].split())
    assert text._parse_decimals(rows[:text.CHUNK_ROWS], per_row) is not None
    data = parse_bvh(path).data
    n_one = 3600  # the synthetic walk: 60 s at 60 fps, written once and repeated
    assert rows[n_one:] == rows[:7001 - n_one]
    np.testing.assert_array_equal(data[n_one:], data[:7001 - n_one])


@pytest.mark.parametrize("newline", ["\n", "\r\n"])
def test_the_byte_path_reads_what_the_rows_path_reads_across_chunks(monkeypatch, newline):
    monkeypatch.setattr(text, "CHUNK_BYTES", 1000)  # many blocks, each ending at a newline
    rng = np.random.default_rng(3)
    rows = _rows(rng.normal(size=(400, 7)) * 100.0, ".6f")
    raw = ("HEAD\n" + newline.join(rows) + newline + "  \n").encode()
    start, stop = 5, len(raw.rstrip())
    got = text.parse_row_bytes(raw, len(rows), 7, start=start, stop=stop)
    assert got is not None
    np.testing.assert_array_equal(_bits(got), _bits(text.parse_rows(rows, 7)))


def test_the_byte_path_refuses_what_it_cannot_read_so_the_reader_names_the_line():
    rows = _rows(np.ones((50, 3)), ".6f")
    ok = ("\n".join(rows)).encode()
    assert text.parse_row_bytes(ok, 50, 3) is not None  # the last row without its newline
    assert text.parse_row_bytes(ok, 51, 3) is None  # a row fewer than the header says
    assert text.parse_row_bytes(ok, 49, 3) is None  # a row more
    for bad in ("1.000000 1.000000", "1.000000 1.000000 1.000000 1.000000", "1.000000 nan 1.000000",
                "1.0 1.000000 1.000000", "1.000000 1e8.000000 1.000000"):
        broken = rows[:]
        broken[20] = bad
        assert text.parse_row_bytes("\n".join(broken).encode(), 50, 3) is None, bad
    big = rows[:]
    big[3] = "1.000000 99999999.000000 1.000000"  # beyond MAX_ABS
    assert text.parse_row_bytes("\n".join(big).encode(), 50, 3) is None
