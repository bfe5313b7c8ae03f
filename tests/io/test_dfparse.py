"""magfit.io.dfparse on hand-built DataFlash bytes, damaged files, and pymavlink as oracle.

The bytes are packed here with :mod:`struct` (independent of the parser's numpy dtypes),
following AP_Logger's layout: ``0xA3 0x95 <type> <payload>``, little endian, packed; the
type-128 ``FMT`` message (``BBnNZ``, 89 bytes) defines each other type first.
"""

from __future__ import annotations

import struct
from contextlib import closing

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from helpers import DataflashWriter, write_dataflash
from magfit.core.errors import InputError
from magfit.io import dfparse
from magfit.io.dfparse import message_counts, read_messages, scan_dataflash

HEAD = b"\xa3\x95"


def fmt_message(kind: int, length: int, name: str, fmt: str, cols: str) -> bytes:
    body = struct.pack("<BB4s16s64s", kind, length, name.encode(), fmt.encode(), cols.encode())
    return HEAD + bytes([128]) + body


FMT_OF_FMT = fmt_message(128, 89, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns")
# every format character of AP_Logger's LogStructure.h, plus g (half float)
NUMS = (200, "NUMS", "bBhHiIqQMfdg", "b,B,h,H,i,I,q,Q,M,f,d,g", "<bBhHiIqQBfd2s")
SCAL = (201, "SCAL", "cCeELnNZa", "c,C,e,E,L,n,N,Z,a", "<hHiIi4s16s64s64s")
NUMS_VALUES = (-128, 255, -32768, 65535, -(2**31), 2**32 - 1, -(2**63), 2**64 - 1, 7, 0.5,
               -1e300, b"\x00\x3e")  # fmt: skip
A_ARRAY = list(range(-16, 16))
SCAL_VALUES = (-1234, 65535, -123456, 4_000_000_000, -353632610, b"AB\0\0",
               b"COMPASS_OFS_X\0\0\0", "70°C".encode() + b"\0junk" + b"\0" * 53,
               struct.pack("<32h", *A_ARRAY))  # fmt: skip


def message(spec, values) -> bytes:
    return HEAD + bytes([spec[0]]) + struct.pack(spec[4], *values)


def length(spec) -> int:
    return 3 + struct.calcsize(spec[4])


def every_char_log() -> bytes:
    out = FMT_OF_FMT
    for spec in (NUMS, SCAL):
        out += fmt_message(spec[0], length(spec), spec[1], spec[2], spec[3])
    return out + message(NUMS, NUMS_VALUES) + message(SCAL, SCAL_VALUES) * 2


def test_every_format_character_against_hand_computed_values(tmp_path):
    path = tmp_path / "all.bin"
    path.write_bytes(every_char_log())
    out = read_messages(path, ["NUMS", "SCAL"])
    n, s = out["NUMS"], out["SCAL"]
    assert n["b"][0] == -128 and n["B"][0] == 255 and n["h"][0] == -32768
    assert n["H"][0] == 65535 and n["i"][0] == -(2**31) and n["I"][0] == 2**32 - 1
    assert int(n["q"][0]) == -(2**63) and int(n["Q"][0]) == 2**64 - 1 and n["M"][0] == 7
    assert n["f"][0] == 0.5 and n["d"][0] == -1e300
    assert float(n["g"][0]) == 1.5  # half 0x3E00: sign 0, exponent 15 (bias 15), 1 + 1/2
    assert len(s["c"]) == 2
    assert s["c"][0] == -12.34 and s["C"][0] == 655.35 and s["e"][0] == -1234.56
    assert s["E"][0] == 40_000_000.0 and s["L"][0] == -35.3632610
    assert s["n"][0] == "AB" and s["N"][0] == "COMPASS_OFS_X" and s["Z"][1] == "70°C"
    assert s["a"].shape == (2, 32) and s["a"][1].tolist() == A_ARRAY
    scan = scan_dataflash(path)
    assert scan.counts == {"FMT": 3, "NUMS": 1, "SCAL": 2}
    assert scan.skipped_bytes == 0 and scan.torn == 0
    assert scan.formats["SCAL"].length == length(SCAL) == 167


def test_block_boundaries_do_not_change_the_result(tmp_path, monkeypatch):
    path = tmp_path / "log.bin"
    write_dataflash(path, n=60)
    whole = scan_dataflash(path, ["MAG", "PARM"])
    for block in (7, 64, 89, 257):
        monkeypatch.setattr(dfparse, "BLOCK_BYTES", block)
        part = scan_dataflash(path, ["MAG", "PARM"])
        assert part.counts == whole.counts and part.skipped_bytes == 0
        for name, cols in whole.messages.items():
            for col, values in cols.items():
                np.testing.assert_array_equal(part.messages[name][col], values)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(st.tuples(st.integers(0, 10**6), st.binary(min_size=1, max_size=40)), max_size=6),
    st.integers(0, 200),
    st.sampled_from([5, 64, 300, 1000]),
)
def test_damage_reads_the_same_in_any_block_size(tmp_path_factory, patches, cut, block):
    folder = tmp_path_factory.mktemp("blocks")
    clean = folder / "clean.bin"
    write_dataflash(clean, n=20)
    data = bytearray(clean.read_bytes())
    for at, junk in patches:  # overwrite or insert junk
        at %= len(data)
        if at % 2:
            data[at : at + len(junk)] = junk
        else:
            data[at:at] = junk
    path = folder / "damaged.bin"
    path.write_bytes(bytes(data[: len(data) - cut]))
    try:
        whole = scan_dataflash(path, ["MAG", "PARM"])
    except InputError:
        return
    original = dfparse.BLOCK_BYTES
    try:
        dfparse.BLOCK_BYTES = block
        part = scan_dataflash(path, ["MAG", "PARM"])
    finally:
        dfparse.BLOCK_BYTES = original
    assert (part.counts, part.skipped_bytes, part.torn) == (
        whole.counts,
        whole.skipped_bytes,
        whole.torn,
    )
    for name, cols in whole.messages.items():
        for col, values in cols.items():
            np.testing.assert_array_equal(part.messages[name][col], values)


def test_garbage_between_messages_is_skipped_and_counted(tmp_path):
    w = DataflashWriter()
    w.write("PARM", 1000, "A", 1.0)
    # a stray header of a defined type (PARM, 31 bytes) whose end is not a header
    garbage = b"\x00\xff" + HEAD + bytes([129]) + b"\x01" * 40 + HEAD
    data = bytes(w.out) + garbage
    w2 = DataflashWriter()
    start = len(w2.out)
    w2.write("PARM", 2000, "B", 2.0)
    w2.write("PARM", 3000, "C", 3.0)
    data += bytes(w2.out[start:])
    path = tmp_path / "garbage.bin"
    path.write_bytes(data)
    scan = scan_dataflash(path, ["PARM"])
    assert scan.messages["PARM"]["Name"].tolist() == ["A", "B", "C"]
    assert scan.messages["PARM"]["Value"].tolist() == [1.0, 2.0, 3.0]
    assert scan.skipped_bytes == len(garbage) and scan.torn == 0


def test_torn_last_message_is_dropped_and_counted(tmp_path):
    w = DataflashWriter()
    for k in range(3):
        w.write("PARM", 1000 * k, f"P{k}", float(k))
    path = tmp_path / "torn.bin"
    path.write_bytes(bytes(w.out)[:-5])
    scan = scan_dataflash(path, ["PARM"])
    assert scan.messages["PARM"]["Name"].tolist() == ["P0", "P1"]
    assert scan.torn == 1 and scan.skipped_bytes == 31 - 5  # PARM: 3 + 8 + 16 + 4 bytes


def test_a_declared_length_that_disagrees_with_the_format(tmp_path):
    # type 202 claims 255 bytes for a format of 8: its messages cannot be decoded
    data = FMT_OF_FMT + fmt_message(202, 255, "HUGE", "Q", "TimeUS")
    data += fmt_message(NUMS[0], length(NUMS), NUMS[1], NUMS[2], NUMS[3])
    data += (HEAD + bytes([202]) + struct.pack("<Q", 5)) * 3 + message(NUMS, NUMS_VALUES)
    path = tmp_path / "huge.bin"
    path.write_bytes(data)
    with pytest.raises(InputError, match="HUGE: format Q takes 8 bytes, its FMT declares 252"):
        read_messages(path, ["HUGE"])
    scan = scan_dataflash(path, ["NUMS"])
    assert scan.messages["NUMS"]["b"].tolist() == [-128]
    assert scan.skipped_bytes == 3 * 11 and "HUGE" not in scan.counts


def test_conflicting_fmt_is_ignored_and_counted(tmp_path):
    data = every_char_log() + fmt_message(NUMS[0], 20, "OTHR", "Q", "TimeUS")
    data += message(NUMS, NUMS_VALUES)
    path = tmp_path / "conflict.bin"
    path.write_bytes(data)
    scan = scan_dataflash(path, ["NUMS"])
    assert scan.fmt_conflicts == 1 and scan.counts["NUMS"] == 2 and scan.skipped_bytes == 0


@pytest.mark.parametrize(
    ("content", "match"),
    [(b"", "is empty"), (b"\xa3\x95\x05hello", "no FMT message"), (b"x" * 50, "larger than 40")],
)
def test_refused_files(tmp_path, content, match):
    path = tmp_path / "bad.bin"
    path.write_bytes(content)
    with pytest.raises(InputError, match=match):
        read_messages(path, ["MAG"], max_bytes=40)
    with pytest.raises(InputError, match="not found"):
        message_counts(tmp_path / "missing.bin")


def test_header_spam_ends_with_everything_skipped(tmp_path):
    # a header every 2 bytes, and FMT headers every 3: candidates everywhere, none valid
    spam = HEAD * 300_000 + (HEAD + bytes([128])) * 100_000
    path = tmp_path / "spam.bin"
    path.write_bytes(every_char_log() + spam)
    scan = scan_dataflash(path, ["NUMS"])
    assert scan.counts["NUMS"] == 1 and scan.skipped_bytes == len(spam)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=1500), st.booleans(), st.integers(0, 2**32 - 1))
def test_random_bytes_raise_only_input_error(tmp_path_factory, noise, prefix, seed):
    data = noise
    if prefix:  # a valid log, then header-free noise with two real messages spliced in
        noise = noise.replace(b"\xa3", b"")
        cut = int(np.random.default_rng(seed).integers(0, len(noise) + 1))
        good = every_char_log()
        data = good + noise[:cut] + good[-2 * length(SCAL) :] + noise[cut:]
    path = tmp_path_factory.mktemp("rand") / "r.bin"
    path.write_bytes(data)
    try:
        scan = scan_dataflash(path, ["NUMS", "SCAL", "FMT"])
    except InputError:
        return
    # every byte is in exactly one message or skipped
    covered = sum(scan.counts[k] * (89 if k == "FMT" else scan.formats[k].length)
                  for k in scan.counts)  # fmt: skip
    assert covered + scan.skipped_bytes == len(data)
    if prefix:
        # the first copy is followed by a header, the second is in sync
        assert scan.counts["SCAL"] == 4 and scan.counts["NUMS"] == 1


def test_oracle_pymavlink_reads_the_same_values(tmp_path):
    dfreader = pytest.importorskip(
        "pymavlink.DFReader", reason="pymavlink (the independent oracle) is not installed"
    )
    motor = np.outer(np.linspace(0, 1, 50), [20.0, -10.0, 35.0])
    logs = {"drone.bin": {"PARM", "MAG", "IMU", "BAT", "CTUN", "RCOU"}, "all.bin": {"NUMS", "SCAL"}}
    write_dataflash(tmp_path / "drone.bin", n=50, motor=motor, throttle=np.linspace(0, 1, 50))
    (tmp_path / "all.bin").write_bytes(every_char_log())
    for name, kinds in logs.items():
        path = tmp_path / name
        scan = scan_dataflash(path, ["PARM", "MAG", "IMU", "BAT", "CTUN", "RCOU", "NUMS", "SCAL"])
        with closing(dfreader.DFReader_binary(str(path), zero_time_base=True)) as reader:
            seen: dict[str, int] = {}
            while (msg := reader.recv_match()) is not None:
                kind = msg.get_type()
                if kind not in scan.messages:
                    continue
                row = seen.get(kind, 0)
                seen[kind] = row + 1
                for col, values in scan.messages[kind].items():
                    expected = getattr(msg, col)
                    got = values[row]
                    if isinstance(expected, str):
                        assert got == expected, (kind, col, row)
                    elif isinstance(expected, int):
                        assert int(got) == expected, (kind, col, row)
                    elif isinstance(expected, float):
                        assert float(got) == expected, (kind, col, row)
                    else:  # "a": array.array of int16
                        assert got.tolist() == list(expected), (kind, col, row)
        assert set(seen) == kinds
        assert seen == {k: len(next(iter(v.values()))) for k, v in scan.messages.items()}
        assert {k: v for k, v in scan.counts.items() if k in seen} == seen
