"""Reed-Solomon error-correction codewords of QR codes over GF(256).

QR codes use GF(2^8) with the primitive polynomial x^8 + x^4 + x^3 + x^2 + 1 (0x11D)
and the generator polynomial prod_{i=0}^{n_ec-1} (x - alpha^i), alpha = 2
(ISO/IEC 18004:2015, 7.5.2). The EC codewords are the remainder of
data(x) * x^n_ec divided by the generator.

The code is linear over GF(2): the EC codewords of ``a XOR b`` are those of ``a`` XOR
those of ``b``. :func:`ec_bit_basis` exploits that to let callers try many values of
some data codewords without re-encoding the whole block.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from sim.errors import InputError

__all__ = ["PRIMITIVE_POLYNOMIAL", "gf_mul", "generator_polynomial", "ec_codewords", "ec_bit_basis"]

#: x^8 + x^4 + x^3 + x^2 + 1, the field polynomial of QR codes.
PRIMITIVE_POLYNOMIAL = 0x11D


def _tables() -> tuple[np.ndarray, np.ndarray]:
    exp = np.zeros(512, dtype=np.int64)
    log = np.zeros(256, dtype=np.int64)
    x = 1
    for i in range(255):
        exp[i] = x
        log[x] = i
        x <<= 1
        if x & 0x100:
            x ^= PRIMITIVE_POLYNOMIAL
    exp[255:510] = exp[:255]
    return exp, log


_EXP, _LOG = _tables()


def gf_mul(a: int, b: int) -> int:
    """Product of two elements of GF(256) (ints in [0, 255])."""
    if a == 0 or b == 0:
        return 0
    return int(_EXP[_LOG[a] + _LOG[b]])


@lru_cache(maxsize=None)
def generator_polynomial(n_ec: int) -> tuple[int, ...]:
    """Coefficients of prod_{i<n_ec} (x - alpha^i), highest degree first (leading 1).

    Returns
    -------
    tuple of n_ec + 1 ints in [0, 255]
    """
    if n_ec < 1:
        raise InputError(f"n_ec must be >= 1, got {n_ec}")
    poly = [1]
    for i in range(n_ec):
        root = int(_EXP[i])
        nxt = poly + [0]
        for k, c in enumerate(poly):
            nxt[k + 1] ^= gf_mul(c, root)
        poly = nxt
    return tuple(poly)


@lru_cache(maxsize=None)
def _mul_table(n_ec: int) -> np.ndarray:
    """(256, n_ec) uint8: row c is c * g(x)[1:] (the generator without its leading 1)."""
    gen = np.array(generator_polynomial(n_ec)[1:], dtype=np.int64)
    table = np.zeros((256, n_ec), dtype=np.uint8)
    nz = gen != 0
    for c in range(1, 256):
        row = np.zeros(n_ec, dtype=np.int64)
        row[nz] = _EXP[_LOG[c] + _LOG[gen[nz]]]
        table[c] = row
    return table


def ec_codewords(data, n_ec: int) -> np.ndarray:
    """Error-correction codewords of one block.

    Parameters
    ----------
    data : (n_data,) int in [0, 255]
        The block's data codewords, first codeword first.
    n_ec : int >= 1
        Number of EC codewords.

    Returns
    -------
    (n_ec,) uint8
        The EC codewords, in the order they follow the data in the block.
    """
    data = np.asarray(data)
    if data.ndim != 1 or np.any(data < 0) or np.any(data > 255):
        raise InputError("data must be a 1-d sequence of codewords in [0, 255]")
    table = _mul_table(int(n_ec))
    rem = np.zeros(n_ec, dtype=np.uint8)
    for d in data.astype(np.int64):
        coef = int(rem[0]) ^ int(d)
        rem[:-1] = rem[1:]
        rem[-1] = 0
        if coef:
            rem ^= table[coef]
    return rem


def ec_bit_basis(n_data: int, n_ec: int, positions) -> np.ndarray:
    """EC codewords caused by each single data bit, for GF(2)-linear updates.

    Parameters
    ----------
    n_data, n_ec : int
        Block size.
    positions : (k,) int
        Data codeword indices in [0, n_data).

    Returns
    -------
    (k, 8, n_ec) uint8
        ``basis[i, b]`` are the EC codewords of the block whose only non-zero data
        codeword is ``1 << b`` at ``positions[i]``. The EC codewords of any block are
        the XOR of the basis rows of its set bits.
    """
    positions = np.asarray(positions, dtype=np.int64).reshape(-1)
    if np.any(positions < 0) or np.any(positions >= n_data):
        raise InputError(f"positions must lie in [0, {n_data})")
    basis = np.zeros((len(positions), 8, n_ec), dtype=np.uint8)
    for i, pos in enumerate(positions):
        for b in range(8):
            unit = np.zeros(n_data, dtype=np.int64)
            unit[pos] = 1 << b
            # only the tail from pos on matters: leading zeros leave the remainder zero
            basis[i, b] = ec_codewords(unit[pos:], n_ec)
    return basis
