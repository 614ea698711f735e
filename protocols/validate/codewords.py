"""From module means to codewords: classification, format information, the reference symbol.

- :func:`classify_modules`: a module is dark when its mean is below its local threshold
  (:func:`sim.measures.local_threshold`), as a decoder's local binarizer reads it;
- :func:`read_format`: error-correction level and mask from the nearest valid format pattern;
- :func:`symbol_reference`: the symbol as it was made, by a Reed-Solomon decode of each
  block of the codewords read (padding and deliberate flips recovered), else the
  expected text re-encoded; with the erroneous codewords per block;
- :func:`symbology_identifier`: the AIM identifier (``]Q1`` ...) from the data's mode indicators.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from carve.qr import (
    ECC_LEVELS,
    MISDECODE_PROTECTION,
    N_MASKS,
    QRSymbol,
    block_layout,
    encode,
    function_pattern_mask,
    read_codewords,
    with_codewords,
)
from carve.rs import rs_correct
from sim.errors import PayloadError
from sim.measures import LOCAL_WINDOW_MODULES, local_threshold

__all__ = [
    "SymbolReference",
    "classify_modules",
    "format_reference",
    "read_format",
    "symbol_reference",
    "symbology_identifier",
]


def classify_modules(module_means: np.ndarray, window: int = LOCAL_WINDOW_MODULES) -> np.ndarray:
    """(n, n) bool: modules read dark, each against its local threshold.

    Parameters
    ----------
    module_means : (n, n) float, gray
    window : int, modules
        Side of the neighbourhood (:func:`sim.measures.local_threshold`).
    """
    means = np.asarray(module_means, dtype=np.float64)
    return means < local_threshold(means, window)


@lru_cache(maxsize=None)
def format_reference(version: int, ecc: str, mask: int) -> np.ndarray:
    """The function-module values (format information included) of a version, level and mask."""
    return encode("0", version=version, ecc=ecc, mask=mask).matrix


def read_format(matrix: np.ndarray, version: int) -> tuple[str, int, int]:
    """Error-correction level and mask from the function modules of a read matrix.

    The read function modules (format information included) are compared with those of
    every level and mask; the nearest wins, as a decoder picks the nearest valid format
    pattern.

    Parameters
    ----------
    matrix : (n, n) bool
        Modules read dark.
    version : int

    Returns
    -------
    ecc : str
    mask : int
    distance : int
        Function modules that differ from the chosen pattern.
    """
    fmask = function_pattern_mask(version)
    matrix = np.asarray(matrix, dtype=bool)
    best = None
    for ecc in ECC_LEVELS:
        for mask in range(N_MASKS):
            dist = int(np.count_nonzero((matrix != format_reference(version, ecc, mask)) & fmask))
            if best is None or dist < best[2]:
                best = (ecc, mask, dist)
    return best


@dataclass(frozen=True, eq=False)
class SymbolReference:
    """The symbol the modules should show and how it was found.

    Attributes
    ----------
    matrix : (n, n) bool or None
        Modules dark in the reference symbol; None when neither a Reed-Solomon decode
        nor the expected text gives one.
    block_errors : tuple of int
        Erroneous codewords per block (-1 for a block beyond correction).
    method : {'rs-decode', 'expected'}
    data_codewords : bytes or None
        The corrected data codewords (blocks in order), when every block decoded.
    """

    matrix: np.ndarray | None
    block_errors: tuple
    method: str
    data_codewords: bytes | None = None


def symbol_reference(
    text: str | None, matrix_read: np.ndarray, version: int, ecc: str, mask: int
) -> SymbolReference:
    """Reference matrix, errors per block and the method that gave them.

    Reed-Solomon decoding of the codewords read comes first: it recovers the symbol as it
    was made, padding and deliberate flips included (a carved code's padding is chosen by
    the module optimizer, so re-encoding its text would count those codewords as errors).
    The re-encoded expected text is the reference only where a block does not decode.
    """
    blocks = block_layout(version, ecc)
    p = MISDECODE_PROTECTION.get((version, ecc), 0)
    read = read_codewords(matrix_read, version, ecc, mask)
    corrected, errors = [], []
    for word, blk in zip(read, blocks):
        fixed, t = rs_correct(word, blk.n_ec, p)
        corrected.append(fixed)
        errors.append(t)
    if all(c is not None for c in corrected):
        base = encode("0", version=version, ecc=ecc, mask=mask)
        ref = with_codewords(base, [c[: blk.n_data] for c, blk in zip(corrected, blocks)])
        data = bytes(int(b) for c, blk in zip(corrected, blocks) for b in c[: blk.n_data])
        return SymbolReference(ref.matrix, tuple(errors), "rs-decode", data)
    if text is not None:
        try:
            expected: QRSymbol | None = encode(text, version=version, ecc=ecc, mask=mask)
        except PayloadError:
            expected = None
        if expected is not None:
            errors_expected = tuple(int(np.count_nonzero(a != b)) for a, b in zip(read, expected.codewords))
            return SymbolReference(expected.matrix, errors_expected, "expected")
    return SymbolReference(None, tuple(errors), "rs-decode")


#: Bits of the character count indicator per mode, for versions 1-9, 10-26, 27-40.
_COUNT_BITS = {0b0001: (10, 12, 14), 0b0010: (9, 11, 13), 0b0100: (8, 16, 16), 0b1000: (8, 10, 12),
               0b1101: (8, 10, 12)}


def _data_bits(mode: int, count: int) -> int:
    if mode == 0b0001:
        return 10 * (count // 3) + (0, 4, 7)[count % 3]
    if mode == 0b0010:
        return 11 * (count // 2) + 6 * (count % 2)
    if mode == 0b0100:
        return 8 * count
    return 13 * count  # kanji, hanzi


def symbology_identifier(data_codewords: bytes, version: int) -> str | None:
    """AIM symbology identifier of a QR Code 2005 symbol from its data codewords.

    ``]Q1`` plain; ``]Q2`` with an ECI; ``]Q3`` / ``]Q4`` FNC1 in first position without /
    with ECI; ``]Q5`` / ``]Q6`` FNC1 in second position without / with ECI (ISO/IEC 18004
    Annex F). None when the bit stream does not parse.

    Examples
    --------
    >>> from carve.qr import encode, block_layout
    >>> s = encode("HELLO", ecc="M")
    >>> symbology_identifier(bytes(int(b) for c, blk in zip(s.codewords, block_layout(1, "M")) for b in c[:blk.n_data]), 1)
    ']Q1'
    """
    bits = "".join(f"{b:08b}" for b in data_codewords)
    band = 0 if version <= 9 else 1 if version <= 26 else 2
    pos, eci, fnc1 = 0, False, 0

    def take(n: int) -> int | None:
        nonlocal pos
        if n == 0:
            return 0
        if pos + n > len(bits):
            return None
        value = int(bits[pos : pos + n], 2)
        pos += n
        return value

    while len(bits) - pos >= 4:
        mode = take(4)
        if mode == 0:
            break
        if mode == 0b0111:  # ECI designator: 1, 2 or 3 bytes by its leading bits
            first = take(8)
            if first is None:
                return None
            extra = 0 if first < 0x80 else 1 if first < 0xC0 else 2
            if take(8 * extra) is None and extra:
                return None
            eci = True
        elif mode == 0b0101:
            fnc1 = 1
        elif mode == 0b1001:
            fnc1 = 2
            if take(8) is None:
                return None
        elif mode == 0b0011:  # structured append header
            if take(16) is None:
                return None
        elif mode in _COUNT_BITS:
            if mode == 0b1101 and take(4) is None:  # hanzi subset
                return None
            count = take(_COUNT_BITS[mode][band])
            if count is None or take(_data_bits(mode, count)) is None and count:
                return None
        else:
            return None
    number = {0: 2 if eci else 1, 1: 4 if eci else 3, 2: 6 if eci else 5}[fnc1]
    return f"]Q{number}"
