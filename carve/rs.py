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
from typing import Sequence

import numpy as np

from sim.errors import InputError

__all__ = ["PRIMITIVE_POLYNOMIAL", "gf_mul", "generator_polynomial", "ec_codewords", "ec_bit_basis", "rs_correct"]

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
# plain lists for the scalar loops of the decoder (numpy scalars are slow there)
_EXP_LIST, _LOG_LIST = _EXP.tolist(), _LOG.tolist()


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


def rs_correct(block: Sequence[int], n_ec: int, protection: int = 0) -> tuple[np.ndarray | None, int]:
    """Correct one QR Reed-Solomon block (Berlekamp-Massey, Chien search, Forney).

    Parameters
    ----------
    block : (n,) int in [0, 255]
        The block's codewords as read, data then EC (first codeword = highest power).
    n_ec : int
        EC codewords of the block (generator roots alpha^0 .. alpha^(n_ec - 1)).
    protection : int
        Misdecode-protection codewords p: at most (n_ec - p) // 2 errors are corrected.

    Returns
    -------
    corrected : (n,) uint8 or None
        None when the block is beyond correction.
    errors : int
        Erroneous codewords corrected; -1 when beyond correction.

    Examples
    --------
    >>> data = np.arange(1, 14)
    >>> word = np.r_[data, ec_codewords(data, 13)]
    >>> word[[0, 5]] ^= 0x5A
    >>> fixed, t = rs_correct(word, 13)
    >>> t, bool(np.all(fixed[:13] == data))
    (2, True)
    """
    exp, log = _EXP_LIST, _LOG_LIST

    def mul(a, b):
        return 0 if a == 0 or b == 0 else exp[log[a] + log[b]]

    def inv(a):
        return exp[255 - log[a]]

    def poly_eval(coeffs_low_first, x):
        y = 0
        for c in reversed(coeffs_low_first):
            y = mul(y, x) ^ c
        return y

    r = [int(c) for c in block]
    n = len(r)
    synd = []
    for j in range(n_ec):
        s, a = 0, exp[j]
        for c in r:  # Horner from the highest power
            s = mul(s, a) ^ c
        synd.append(s)
    if not any(synd):
        return np.asarray(r, dtype=np.uint8), 0
    # Berlekamp-Massey: error locator lam (lowest degree first)
    lam, prev, length, m, b = [1], [1], 0, 1, 1
    for k in range(n_ec):
        d = synd[k]
        for i in range(1, length + 1):
            if i < len(lam):
                d ^= mul(lam[i], synd[k - i])
        if d == 0:
            m += 1
            continue
        coef = mul(d, inv(b))
        shifted = [0] * m + [mul(coef, c) for c in prev]
        new = [(lam[i] if i < len(lam) else 0) ^ (shifted[i] if i < len(shifted) else 0)
               for i in range(max(len(lam), len(shifted)))]
        if 2 * length <= k:
            prev, length, b, m = lam, k + 1 - length, d, 1
        else:
            m += 1
        lam = new
    while len(lam) > 1 and lam[-1] == 0:
        lam.pop()
    if length != len(lam) - 1 or 2 * length > n_ec - protection:
        return None, -1
    # Chien search over the block's positions: codeword i has locator X = alpha^(n-1-i)
    positions = [i for i in range(n) if poly_eval(lam, exp[(255 - (n - 1 - i)) % 255]) == 0]
    if len(positions) != length:
        return None, -1
    omega = [0] * n_ec
    for i, s in enumerate(synd):
        for j, l in enumerate(lam):
            if i + j < n_ec:
                omega[i + j] ^= mul(s, l)
    dlam = [lam[k] if k % 2 == 1 else 0 for k in range(1, len(lam))]  # formal derivative
    for i in positions:
        x = exp[(n - 1 - i) % 255]
        x_inv = inv(x)
        denom = poly_eval(dlam, x_inv)
        if denom == 0:
            return None, -1
        r[i] ^= mul(x, mul(poly_eval(omega, x_inv), inv(denom)))
    for j in range(n_ec):  # the corrected word must be a codeword
        s, a = 0, exp[j]
        for c in r:
            s = mul(s, a) ^ c
        if s:
            return None, -1
    return np.asarray(r, dtype=np.uint8), length
