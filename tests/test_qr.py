"""carve.qr: the codeword map proved against segno, and the damage threshold against zxing-cpp."""

from __future__ import annotations

import string

import numpy as np
import pytest

from carve.qr import (
    ECC_LEVELS,
    alignment_positions,
    block_layout,
    codeword_map,
    encode,
    function_pattern_mask,
    max_payload_length,
    read_codewords,
    to_image,
    with_codewords,
)
from carve.rs import ec_bit_basis, ec_codewords, generator_polynomial
from sim.errors import InputError, PayloadError

segno = pytest.importorskip("segno")
import segno.consts as sconsts  # noqa: E402
import segno.encoder as senc  # noqa: E402

SEGNO_LEVEL = {"L": 1, "M": 0, "Q": 3, "H": 2}
MODES = ("numeric", "alphanumeric", "byte")
ALPHABETS = {
    "numeric": string.digits,
    "alphanumeric": string.digits + string.ascii_uppercase + " $%*+-./:",
    "byte": string.ascii_lowercase + string.digits + "!#&?=",
}
MODE_CHAR = {"numeric": "1", "alphanumeric": "A", "byte": "a"}
#: Remainder bits per version (ISO/IEC 18004 Table 1).
REMAINDER = {
    v: 7 if 2 <= v <= 6 else 3 if 14 <= v <= 20 or 28 <= v <= 34 else 4 if 21 <= v <= 27 else 0 for v in range(1, 41)
}


def _fits(payload: str, version: int, ecc: str) -> bool:
    seg = senc.prepare_data(payload, None, None)
    return sconsts.SYMBOL_CAPACITY[version][SEGNO_LEVEL[ecc]] >= seg.bit_length_with_overhead(version, False)


def _filling_payload(version: int, ecc: str, mode: str, seed: int) -> str:
    """The longest seeded random payload of ``mode`` that fits the version and level."""
    rng = np.random.default_rng(seed)
    n = max_payload_length(version, ecc, mode)
    text = "".join(rng.choice(list(ALPHABETS[mode]), size=n))
    return MODE_CHAR[mode] + text[1:]  # keeps segno in the mode (not all digits, a lower case letter)


def _segno_codewords(payload: str, version: int, ecc: str):
    """segno's own data and EC blocks, from its encoder internals (not from carve)."""
    level = SEGNO_LEVEL[ecc]
    segments = senc.prepare_data(payload, None, None)
    buff = senc.Buffer()
    for segment in segments:
        senc.write_segment(buff, segment, None, senc.version_range(version), False)
    capacity = sconsts.SYMBOL_CAPACITY[version][level]
    senc.write_terminator(buff, capacity, None, len(buff))
    senc.write_padding_bits(buff, version, len(buff))
    senc.write_pad_codewords(buff, version, capacity, len(buff))
    data_blocks, error_blocks = senc.make_blocks(sconsts.ECC[version][level], buff)
    return [bytes(d) + bytes(e) for d, e in zip(data_blocks, error_blocks)]


CASES = [(v, e) for v in range(1, 41) for e in ECC_LEVELS]


@pytest.mark.parametrize("version,ecc", CASES)
def test_map_reads_segno_codewords(version, ecc):
    """Codewords read out of segno's matrix through the map = what segno encoded."""
    i = ECC_LEVELS.index(ecc)
    mode = MODES[(version + i) % 3]
    payload = _filling_payload(version, ecc, mode, seed=100 * version + i)
    mask = (version * 3 + i) % 8
    sym = encode(payload, version=version, ecc=ecc, mask=mask)  # sym.matrix is segno's matrix
    assert sym.mode == mode
    expected = _segno_codewords(payload, version, ecc)
    got = read_codewords(sym.matrix, version, ecc, mask)
    assert [bytes(g) for g in got] == expected
    assert [bytes(c) for c in sym.codewords] == expected  # own RS encoder = segno's


@pytest.mark.parametrize("version,ecc,mode", [(1, "H", "numeric"), (9, "Q", "alphanumeric"), (10, "Q", "alphanumeric"),
                                              (27, "L", "byte"), (40, "L", "numeric"), (26, "M", "byte")])
def test_max_payload_length(version, ecc, mode):
    n = max_payload_length(version, ecc, mode)
    assert _fits(MODE_CHAR[mode] * n, version, ecc)
    assert not _fits(MODE_CHAR[mode] * (n + 1), version, ecc)


def test_segno_matrix_is_untouched():
    payload = "shadow qr"
    raw = segno.make(payload, error="Q", version=3, mask=5, micro=False, boost_error=False)
    matrix = np.array([list(r) for r in raw.matrix], dtype=bool)
    assert np.array_equal(encode(payload, version=3, ecc="Q", mask=5).matrix, matrix)


@pytest.mark.parametrize("version,ecc,payload", [(1, "L", "12345"), (2, "H", "HELLO"), (5, "Q", "shadow qr"),
                                                  (9, "M", "x" * 100)])
def test_map_with_segno_best_mask(version, ecc, payload):
    sym = encode(payload, version=version, ecc=ecc)
    got = read_codewords(sym.matrix, version, ecc, sym.mask)
    assert [bytes(g) for g in got] == _segno_codewords(payload, version, ecc)


@pytest.mark.parametrize("version", range(1, 41))
def test_function_mask_matches_segno(version):
    n = 4 * version + 17
    fm = senc.make_matrix(n, n)
    senc.add_finder_patterns(fm, n, n)
    senc.add_alignment_patterns(fm, n, n)
    segno_function = np.array([list(r) for r in fm]) != 0x2
    segno_function[n - 8, 8] = True  # the dark module
    assert np.array_equal(function_pattern_mask(version), segno_function)
    if version > 1:
        assert alignment_positions(version) == tuple(sconsts.ALIGNMENT_POS[version - 2])


@pytest.mark.parametrize("version,ecc", [(1, "L"), (2, "M"), (7, "Q"), (14, "H"), (21, "L"), (28, "M"), (40, "H")])
def test_map_covers_every_bit_once(version, ecc):
    cmap = codeword_map(version, ecc)
    blocks = block_layout(version, ecc)
    fmask = function_pattern_mask(version)
    region = cmap[..., 0] >= 0
    assert not np.any(region & fmask)
    assert int((~fmask & ~region).sum()) == REMAINDER[version]
    keys = cmap[region]
    assert len({tuple(k) for k in keys}) == len(keys) == 8 * sum(b.n_total for b in blocks)
    assert set(keys[:, 2]) == set(range(8))


@pytest.mark.parametrize(
    "version,ecc,max_errors",
    [(1, "L", 2), (1, "M", 4), (1, "Q", 6), (1, "H", 8), (2, "L", 4), (3, "L", 7), (2, "M", 8), (4, "M", 9),
     (40, "H", 15)],
)
def test_max_errors_table(version, ecc, max_errors):
    """Half the EC codewords less ISO/IEC 18004 Table 9's misdecode protection."""
    assert {b.max_errors for b in block_layout(version, ecc)} == {max_errors}


def test_block_layout_totals():
    for v in range(1, 41):
        n_modules = int((~function_pattern_mask(v)).sum())
        for e in ECC_LEVELS:
            blocks = block_layout(v, e)
            assert 8 * sum(b.n_total for b in blocks) + REMAINDER[v] == n_modules
            assert 8 * sum(b.n_data for b in blocks) == sconsts.SYMBOL_CAPACITY[v][SEGNO_LEVEL[e]]


def test_rs_reference_values():
    # ISO/IEC 18004 Annex I example "01234567", 1-M: data and EC codewords
    data = [16, 32, 12, 86, 97, 128, 236, 17, 236, 17, 236, 17, 236, 17, 236, 17]
    assert list(ec_codewords(data, 10)) == [165, 36, 212, 193, 237, 54, 199, 135, 44, 85]
    assert generator_polynomial(7) == (1, 127, 122, 154, 164, 11, 68, 117)
    with pytest.raises(InputError):
        ec_codewords([256], 10)


def test_rs_is_gf2_linear():
    rng = np.random.default_rng(3)
    data = rng.integers(0, 256, 20)
    basis = ec_bit_basis(20, 16, [5, 19])
    other = data.copy()
    other[5] ^= 0b1010_0001
    expected = ec_codewords(data, 16) ^ basis[0, 0] ^ basis[0, 5] ^ basis[0, 7]
    assert np.array_equal(ec_codewords(other, 16), expected)


def test_with_codewords_keeps_payload():
    sym = encode("HELLO", version=3, ecc="M", mask=2)
    free = sym.free_codewords()
    assert free and sym.n_fixed_data == sym.n_data_total - len(free)
    data = [sym.data_codewords(k).copy() for k in range(len(sym.blocks))]
    for k, i in free:
        data[k][i] = 0
    for mask in (2, 5):
        new = with_codewords(sym, data, mask=mask)
        got = read_codewords(new.matrix, 3, "M", mask)
        assert [bytes(g) for g in got] == [bytes(c) for c in new.codewords]
        import zxingcpp

        assert zxingcpp.read_barcodes(to_image(new.matrix))[0].text == "HELLO"


def test_to_image():
    img = to_image(np.eye(3, dtype=bool), module_px=2, quiet_zone=1)
    assert img.shape == (10, 10) and img.dtype == np.uint8
    assert img[2, 2] == 0 and img[0, 0] == 255 and img[2, 4] == 255


def test_payload_too_long_says_what_fits():
    with pytest.raises(PayloadError, match=r"at most 62 bytes.*smallest version that fits at level M is 5"):
        encode("x" * 70, version=4, ecc="M")
    with pytest.raises(PayloadError, match="numeric mode"):
        encode("1" * 50, version=1, ecc="H")
    with pytest.raises(PayloadError, match="use level L"):
        encode("x" * 2500, ecc="M")
    with pytest.raises(PayloadError, match="no QR code holds it"):
        encode("x" * 3000, ecc="L")


@pytest.mark.parametrize(
    "kwargs,match",
    [({"ecc": "X"}, "error correction level"), ({"ecc": 1}, "ecc"), ({"mask": 8}, r"mask must be .*\[0, 7\]"),
     ({"mask": -1}, "mask"), ({"mask": True}, "mask"), ({"version": 0}, r"\[1, 40\]"), ({"version": 41}, r"\[1, 40\]"),
     ({"version": 2.0}, "integer")],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(InputError, match=match):
        encode("HELLO", **kwargs)


def test_bad_payload_type():
    with pytest.raises(InputError, match="str or bytes"):
        encode(12345)


def test_lower_case_level_and_result_frozen():
    sym = encode("HELLO", ecc="q")
    assert sym.ecc == "Q"
    with pytest.raises(ValueError):
        sym.matrix[0, 0] = False


# --- damage threshold with a real decoder ------------------------------------------

DAMAGE_VERSIONS = (1, 2, 3, 4, 5, 7, 10, 13, 17, 22, 27, 33, 40)


@pytest.mark.parametrize("version,ecc", [(v, e) for v in DAMAGE_VERSIONS for e in ECC_LEVELS])
def test_zxing_damage_threshold(version, ecc):
    """Inverting k whole codewords of one block: read while k <= max_errors, not when far past."""
    zxingcpp = pytest.importorskip("zxingcpp")
    i = ECC_LEVELS.index(ecc)
    rng = np.random.default_rng(1000 * version + i)
    payload = _filling_payload(version, ecc, MODES[(version + i) % 3], seed=version + 7 * i)
    sym = encode(payload, version=version, ecc=ecc, mask=int(rng.integers(8)))
    blk = int(rng.integers(len(sym.blocks)))
    b = sym.blocks[blk]
    cmap = sym.codeword_map

    def damaged(k: int) -> np.ndarray:
        chosen = rng.choice(b.n_total, size=k, replace=False)
        hit = (cmap[..., 0] == blk) & np.isin(cmap[..., 1], chosen)
        assert int(hit.sum()) == 8 * k
        return sym.matrix ^ hit

    def read(matrix) -> str | None:
        found = zxingcpp.read_barcodes(to_image(matrix))
        return found[0].text if found else None

    assert read(damaged(b.max_errors)) == payload
    beyond = b.n_ec // 2 + 2  # past what any RS decoder of this block can correct
    assert read(damaged(beyond)) != payload
