"""QR symbols with an exact map from modules to codeword bits.

:func:`encode` makes a QR code (Model 2, versions 1-40, levels L/M/Q/H) with segno and
adds what module optimization needs: which modules are function patterns, and for
every data/EC module the (block, codeword, bit) it carries. The map is derived here
from the standard's placement (ISO/IEC 18004:2015, 7.7: two-module-wide columns in a
zigzag from the bottom right, skipping function modules and the vertical timing
column; data codewords of all blocks interleaved, then their EC codewords) and is
checked against segno's matrices in the tests, not taken from segno.

:func:`with_codewords` rewrites the data region of a symbol with other data
codewords (EC recomputed by :mod:`carve.rs`) under any mask: the free choices that
:mod:`carve.modules` exploits.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from carve.rs import ec_codewords
from carve.settings import DEFAULT_ECC, ECC_LEVELS  # defined with every carve setting
from sim.checks import check_positive_int, validate_method
from sim.errors import InputError, PayloadError

__all__ = [
    "ECC_LEVELS",
    "MIN_VERSION",
    "MAX_VERSION",
    "N_MASKS",
    "MISDECODE_PROTECTION",
    "IMAGE_MODULE_PX",
    "IMAGE_QUIET_ZONE",
    "Block",
    "QRSymbol",
    "encode",
    "with_codewords",
    "read_codewords",
    "block_layout",
    "alignment_positions",
    "function_pattern_mask",
    "codeword_map",
    "mask_pattern",
    "symbol_size",
    "to_image",
    "max_payload_length",
    "MODES",
]

MIN_VERSION = 1
MAX_VERSION = 40
#: Data mask patterns 0-7 (ISO/IEC 18004:2015, Table 10).
N_MASKS = 8
#: Misdecode-protection codewords p of ISO/IEC 18004:2015 Table 9 (zero elsewhere):
#: a block of these symbols corrects only (n_ec - p) // 2 codewords.
MISDECODE_PROTECTION = {(1, "L"): 3, (1, "M"): 2, (1, "Q"): 1, (1, "H"): 1, (2, "L"): 2, (3, "L"): 1}
#: Defaults of :func:`to_image`: pixels per module and quiet zone (modules, ISO minimum 4).
IMAGE_MODULE_PX = 4
IMAGE_QUIET_ZONE = 4

_SEGNO_LEVEL = {"L": 1, "M": 0, "Q": 3, "H": 2}
_MODE_NAMES = {1: "numeric", 2: "alphanumeric", 4: "byte", 8: "kanji", 13: "hanzi"}
_MODE_UNIT = {1: "digits", 2: "characters", 4: "bytes", 8: "kanji characters", 13: "hanzi characters"}


@dataclass(frozen=True)
class Block:
    """One Reed-Solomon block of a symbol.

    Attributes
    ----------
    n_data, n_ec : int
        Data and error-correction codewords of the block.
    max_errors : int
        Erroneous codewords the block survives: (n_ec - p) // 2 with p the
        misdecode-protection codewords (:data:`MISDECODE_PROTECTION`).
    """

    n_data: int
    n_ec: int
    max_errors: int

    @property
    def n_total(self) -> int:
        """Codewords in the block, data and EC."""
        return self.n_data + self.n_ec


@dataclass(frozen=True)
class QRSymbol:
    """A QR symbol and the knowledge of where each codeword bit lies.

    Attributes
    ----------
    payload : str or bytes
        What the symbol encodes.
    version : int in [1, 40]
    ecc : {'L', 'M', 'Q', 'H'}
    mask : int in [0, 7]
    matrix : (h, w) bool
        True = dark, without quiet zone; row 0 at the top.
    function_mask : (h, w) bool
        Finder, separator, timing, alignment, format and version modules (the dark
        module included).
    codeword_map : (h, w, 3) int
        For each data/EC module (block index, codeword index within the block with
        data codewords first then EC codewords, bit index with 7 the most
        significant); -1 elsewhere, remainder bits included.
    blocks : tuple of Block
        In the standard's order.
    codewords : tuple of (n_total,) uint8 arrays
        Each block's codewords, data then EC, as placed in ``matrix``.
    n_fixed_data : int
        Leading data codewords (blocks concatenated in order) that hold the message:
        mode, count, data, terminator and the bits up to the codeword boundary. The
        codewords after them are padding that decoders ignore.
    mode : str
        'numeric', 'alphanumeric', 'byte', ... (modes joined by '+' if several).
    """

    payload: str | bytes
    version: int
    ecc: str
    mask: int
    matrix: np.ndarray = field(repr=False)
    function_mask: np.ndarray = field(repr=False)
    codeword_map: np.ndarray = field(repr=False)
    blocks: tuple[Block, ...] = field(repr=False)
    codewords: tuple[np.ndarray, ...] = field(repr=False)
    n_fixed_data: int = 0
    mode: str = "byte"

    @property
    def size(self) -> int:
        """Modules per side (4 * version + 17)."""
        return self.matrix.shape[0]

    @property
    def n_data_total(self) -> int:
        """Data codewords over all blocks."""
        return sum(b.n_data for b in self.blocks)

    def data_codewords(self, block: int) -> np.ndarray:
        """(n_data,) uint8: the data codewords of block ``block``."""
        return self.codewords[block][: self.blocks[block].n_data]

    def ec_codewords(self, block: int) -> np.ndarray:
        """(n_ec,) uint8: the EC codewords of block ``block``."""
        return self.codewords[block][self.blocks[block].n_data :]

    def free_codewords(self) -> list[tuple[int, int]]:
        """(block, codeword index) of every padding data codeword: free to change."""
        out = []
        start = 0
        for b, blk in enumerate(self.blocks):
            for i in range(blk.n_data):
                if start + i >= self.n_fixed_data:
                    out.append((b, i))
            start += blk.n_data
        return out


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.ascontiguousarray(arr)
    arr.setflags(write=False)
    return arr


def _check_version(version) -> int:
    if isinstance(version, bool) or not isinstance(version, (int, np.integer)):
        raise InputError(f"version must be an integer in [1, 40] or None, got {version!r}")
    if not MIN_VERSION <= version <= MAX_VERSION:
        raise InputError(
            f"version must be in [1, 40] (Micro QR is not supported), got {version}"
        )
    return int(version)


def _check_ecc(ecc) -> str:
    if not isinstance(ecc, str):
        raise InputError(f"ecc must be one of {', '.join(ECC_LEVELS)}, got {ecc!r}")
    return validate_method(ecc.upper(), ECC_LEVELS, "error correction level")


def _check_mask(mask) -> int | None:
    if mask is None:
        return None
    if isinstance(mask, bool) or not isinstance(mask, (int, np.integer)) or not 0 <= mask < N_MASKS:
        raise InputError(f"mask must be an integer in [0, 7] or None (best by the standard's penalty), got {mask!r}")
    return int(mask)


def symbol_size(version: int) -> int:
    """Modules per side of a version: 4 * version + 17."""
    return 4 * _check_version(version) + 17


@lru_cache(maxsize=None)
def block_layout(version: int, ecc: str) -> tuple[Block, ...]:
    """The Reed-Solomon blocks of a version and level, in the standard's order."""
    import segno.consts as consts

    version, ecc = _check_version(version), _check_ecc(ecc)
    p = MISDECODE_PROTECTION.get((version, ecc), 0)
    blocks = []
    for info in consts.ECC[version][_SEGNO_LEVEL[ecc]]:
        n_ec = info.num_total - info.num_data
        blocks += [Block(info.num_data, n_ec, (n_ec - p) // 2)] * info.num_blocks
    return tuple(blocks)


@lru_cache(maxsize=None)
def alignment_positions(version: int) -> tuple[int, ...]:
    """Row/column centres of the alignment patterns (ISO/IEC 18004 Annex E)."""
    version = _check_version(version)
    if version == 1:
        return ()
    n = version // 7 + 2
    size = 4 * version + 17
    step = 26 if version == 32 else (version * 4 + n * 2 + 1) // (n * 2 - 2) * 2
    pos = [size - 7 - i * step for i in range(n - 1)]
    return tuple([6] + pos[::-1])


@lru_cache(maxsize=None)
def _function_mask(version: int) -> np.ndarray:
    n = 4 * version + 17
    f = np.zeros((n, n), dtype=bool)
    f[:9, :9] = True  # top-left finder + separator + format
    f[:9, n - 8 :] = True  # top-right finder + separator, format row 8
    f[n - 8 :, :9] = True  # bottom-left finder + separator, format column 8, dark module
    f[6, :] = True
    f[:, 6] = True
    centres = alignment_positions(version)
    for r in centres:
        for c in centres:
            if (r, c) in ((6, 6), (6, n - 7), (n - 7, 6)):
                continue
            f[r - 2 : r + 3, c - 2 : c + 3] = True
    if version >= 7:
        f[:6, n - 11 : n - 8] = True
        f[n - 11 : n - 8, :6] = True
    return _frozen(f)


def function_pattern_mask(version: int) -> np.ndarray:
    """(n, n) bool: the function modules of a version (read-only array)."""
    return _function_mask(_check_version(version))


@lru_cache(maxsize=None)
def _placement_order(version: int) -> np.ndarray:
    """(n_modules, 2) int: (row, col) of the encoding region in bit-stream order."""
    f = _function_mask(version)
    n = f.shape[0]
    order = []
    upward = True
    right = n - 1
    while right >= 1:
        if right == 6:  # the vertical timing pattern column is skipped whole
            right = 5
        rows = range(n - 1, -1, -1) if upward else range(n)
        for i in rows:
            for j in (right, right - 1):
                if not f[i, j]:
                    order.append((i, j))
        upward = not upward
        right -= 2
    return np.array(order, dtype=np.int64)


@lru_cache(maxsize=None)
def _codeword_map(version: int, ecc: str) -> np.ndarray:
    blocks = block_layout(version, ecc)
    seq = []
    for i in range(max(b.n_data for b in blocks)):
        seq += [(k, i) for k, b in enumerate(blocks) if i < b.n_data]
    for i in range(max(b.n_ec for b in blocks)):
        seq += [(k, b.n_data + i) for k, b in enumerate(blocks) if i < b.n_ec]
    order = _placement_order(version)
    n = 4 * version + 17
    cmap = np.full((n, n, 3), -1, dtype=np.int64)
    n_bits = 8 * len(seq)
    if n_bits > len(order):  # pragma: no cover - table error
        raise RuntimeError(f"version {version}: {n_bits} codeword bits for {len(order)} modules")
    k = np.arange(n_bits)
    seq_arr = np.array(seq, dtype=np.int64)
    rows, cols = order[:n_bits, 0], order[:n_bits, 1]
    cmap[rows, cols, 0] = seq_arr[k // 8, 0]
    cmap[rows, cols, 1] = seq_arr[k // 8, 1]
    cmap[rows, cols, 2] = 7 - k % 8
    return _frozen(cmap)


def codeword_map(version: int, ecc: str) -> np.ndarray:
    """(n, n, 3) int: (block, codeword, bit) of each data/EC module, -1 elsewhere."""
    return _codeword_map(_check_version(version), _check_ecc(ecc))


@lru_cache(maxsize=None)
def _mask_pattern(mask: int, n: int) -> np.ndarray:
    i, j = np.indices((n, n))
    patterns = (
        lambda: (i + j) % 2 == 0,
        lambda: i % 2 == 0,
        lambda: j % 3 == 0,
        lambda: (i + j) % 3 == 0,
        lambda: (i // 2 + j // 3) % 2 == 0,
        lambda: (i * j) % 2 + (i * j) % 3 == 0,
        lambda: ((i * j) % 2 + (i * j) % 3) % 2 == 0,
        lambda: ((i + j) % 2 + (i * j) % 3) % 2 == 0,
    )
    return _frozen(patterns[mask]())


def mask_pattern(mask: int, size: int) -> np.ndarray:
    """(size, size) bool: where data mask ``mask`` inverts a module (i = row, j = column).

    Applies to the encoding region only; function modules are never masked.
    """
    m = _check_mask(mask)
    if m is None:
        raise InputError("mask must be an integer in [0, 7]")
    return _mask_pattern(m, int(size))


def read_codewords(matrix, version: int, ecc: str, mask: int) -> tuple[np.ndarray, ...]:
    """Read each block's codewords (data then EC) out of a matrix.

    Parameters
    ----------
    matrix : (n, n) bool
        True = dark, no quiet zone, masked as placed in the symbol.
    version, ecc, mask
        The symbol's version, level and mask.

    Returns
    -------
    tuple of (n_total,) uint8 arrays, one per block.
    """
    version, ecc, mask = _check_version(version), _check_ecc(ecc), _check_mask(mask)
    n = 4 * version + 17
    matrix = np.asarray(matrix, dtype=bool)
    if matrix.shape != (n, n):
        raise InputError(f"matrix must have shape ({n}, {n}) for version {version}, got {matrix.shape}")
    cmap = _codeword_map(version, ecc)
    region = cmap[..., 0] >= 0
    bits = (matrix ^ _mask_pattern(mask, n))[region].astype(np.int64)
    blk, idx, bit = cmap[region].T
    blocks = block_layout(version, ecc)
    offsets = np.cumsum([0] + [b.n_total for b in blocks])
    flat = np.zeros(offsets[-1], dtype=np.int64)
    np.add.at(flat, offsets[blk] + idx, bits << bit)
    return tuple(flat[offsets[k] : offsets[k + 1]].astype(np.uint8) for k in range(len(blocks)))


def _place(base: np.ndarray, version: int, ecc: str, mask: int, codewords) -> np.ndarray:
    """Write block codewords into the data region of ``base`` (its other modules kept)."""
    n = 4 * version + 17
    cmap = _codeword_map(version, ecc)
    region = cmap[..., 0] >= 0
    blk, idx, bit = cmap[region].T
    offsets = np.cumsum([0] + [len(c) for c in codewords])
    flat = np.concatenate([np.asarray(c, dtype=np.int64) for c in codewords])
    values = (flat[offsets[blk] + idx] >> bit) & 1
    out = np.array(base, dtype=bool, copy=True)
    out[region] = values.astype(bool) ^ _mask_pattern(mask, n)[region]
    return out


def _segments(payload):
    import segno.encoder as enc

    try:
        return enc.prepare_data(payload, None, None)
    except (ValueError, TypeError) as exc:
        raise PayloadError(f"cannot encode payload {payload!r:.60}: {exc}; pass text or bytes") from exc


MODES = ("numeric", "alphanumeric", "byte", "kanji")


def max_payload_length(version: int, ecc: str, mode: str) -> int:
    """Longest payload of one segment in ``mode`` that fits a version and level.

    Parameters
    ----------
    version : int in [1, 40]
    ecc : {'L', 'M', 'Q', 'H'}
    mode : {'numeric', 'alphanumeric', 'byte', 'kanji'}

    Returns
    -------
    int
        Digits, characters, bytes or kanji characters.

    Examples
    --------
    >>> max_payload_length(4, "M", "byte"), max_payload_length(1, "H", "numeric")
    (62, 17)
    """
    import segno.consts as consts
    import segno.encoder as enc

    version, ecc = _check_version(version), _check_ecc(ecc)
    code = {v: k for k, v in _MODE_NAMES.items()}[validate_method(mode, MODES, "mode")]
    cci = consts.CHAR_COUNT_INDICATOR_LENGTH[code][enc.version_range(version)]
    bits = consts.SYMBOL_CAPACITY[version][_SEGNO_LEVEL[ecc]] - 4 - cci
    if code == 1:
        most = 3 * (bits // 10) + (2 if bits % 10 >= 7 else 1 if bits % 10 >= 4 else 0)
    elif code == 2:
        most = 2 * (bits // 11) + (1 if bits % 11 >= 6 else 0)
    elif code == 4:
        most = bits // 8
    else:
        most = bits // 13
    return max(int(most), 0)


def _capacity_message(payload, segments, version: int | None, ecc: str) -> str:
    import segno.consts as consts

    level = _SEGNO_LEVEL[ecc]
    need = segments.bit_length_with_overhead(1 if version is None else version, False)
    smallest = next(
        (
            v
            for v in range(1, MAX_VERSION + 1)
            if consts.SYMBOL_CAPACITY[v][level] >= segments.bit_length_with_overhead(v, False)
        ),
        None,
    )
    modes = [int(m) for m in segments.modes]
    parts = []
    if version is not None and len(modes) == 1:
        mode = modes[0]
        most = max_payload_length(version, ecc, _MODE_NAMES[mode])
        count = sum(s.char_count for s in segments.segments)
        parts.append(
            f"the payload is {count} {_MODE_UNIT[mode]} in {_MODE_NAMES[mode]} mode ({need} bits) but "
            f"version {version}-{ecc} holds at most {max(most, 0)} {_MODE_UNIT[mode]} in that mode"
        )
    else:
        where = f"version {version}-{ecc}" if version is not None else f"any version at level {ecc}"
        parts.append(f"the payload does not fit {where}")
    if smallest is not None:
        parts.append(f"the smallest version that fits at level {ecc} is {smallest}")
    else:
        lower = [e for e in ECC_LEVELS[: ECC_LEVELS.index(ecc)]]
        fits = [
            e
            for e in lower
            if consts.SYMBOL_CAPACITY[MAX_VERSION][_SEGNO_LEVEL[e]]
            >= segments.bit_length_with_overhead(MAX_VERSION, False)
        ]
        parts.append(
            f"use level {fits[0]}" if fits else "no QR code holds it: shorten the payload"
        )
    return "; ".join(parts)


def encode(payload: str | bytes, *, version: int | None = None, ecc: str = DEFAULT_ECC, mask: int | None = None) -> QRSymbol:
    """Encode a payload as a QR code with its codeword map.

    Parameters
    ----------
    payload : str or bytes
        The message. segno chooses the mode (numeric, alphanumeric, byte, kanji).
    version : int in [1, 40], optional
        The symbol version; the smallest that holds the payload if None.
    ecc : {'L', 'M', 'Q', 'H'}
        Error-correction level (case-insensitive); never raised behind the caller's back.
    mask : int in [0, 7], optional
        Data mask; the standard's lowest-penalty mask if None.

    Returns
    -------
    QRSymbol

    Raises
    ------
    PayloadError
        The payload does not fit the version and level; the message says what fits.
    InputError
        Unknown level, version outside 1-40, mask outside 0-7.

    Examples
    --------
    >>> sym = encode("HELLO", version=1, ecc="Q", mask=3)
    >>> sym.matrix.shape, [b.n_data for b in sym.blocks], sym.blocks[0].max_errors
    ((21, 21), [13], 6)
    """
    import segno
    import segno.consts as consts
    import segno.encoder as enc

    ecc = _check_ecc(ecc)
    mask = _check_mask(mask)
    if version is not None:
        version = _check_version(version)
    if not isinstance(payload, (str, bytes)):
        raise InputError(f"payload must be str or bytes, got {type(payload).__name__}")
    segments = _segments(payload)
    level = _SEGNO_LEVEL[ecc]

    def fits(v: int) -> bool:
        return consts.SYMBOL_CAPACITY[v][level] >= segments.bit_length_with_overhead(v, False)

    if version is None:
        version = next((v for v in range(1, MAX_VERSION + 1) if fits(v)), None)
        if version is None:
            raise PayloadError(_capacity_message(payload, segments, None, ecc))
    elif not fits(version):
        raise PayloadError(_capacity_message(payload, segments, version, ecc))

    # segno's own bit stream up to the data codewords (ISO/IEC 18004 7.4)
    capacity = consts.SYMBOL_CAPACITY[version][level]
    buff = enc.Buffer()
    for segment in segments:
        enc.write_segment(buff, segment, None, enc.version_range(version), False)
    enc.write_terminator(buff, capacity, None, len(buff))
    n_fixed = -(-len(buff) // 8)
    enc.write_padding_bits(buff, version, len(buff))
    enc.write_pad_codewords(buff, version, capacity, len(buff))
    blocks = block_layout(version, ecc)
    stream = np.array(list(buff.toints())[: sum(b.n_data for b in blocks)], dtype=np.uint8)
    codewords = []
    start = 0
    for b in blocks:
        data = stream[start : start + b.n_data]
        start += b.n_data
        codewords.append(_frozen(np.concatenate([data, ec_codewords(data, b.n_ec)])))

    qr = segno.make(payload, error=ecc, version=version, mask=mask, micro=False, boost_error=False)
    if qr.version != version or qr.error != ecc:  # pragma: no cover - segno contract
        raise RuntimeError(f"segno made {qr.designator}, asked {version}-{ecc}")
    matrix = np.array([list(row) for row in qr.matrix], dtype=bool)
    return QRSymbol(
        payload=payload,
        version=version,
        ecc=ecc,
        mask=int(qr.mask),
        matrix=_frozen(matrix),
        function_mask=_function_mask(version),
        codeword_map=_codeword_map(version, ecc),
        blocks=blocks,
        codewords=tuple(codewords),
        n_fixed_data=min(n_fixed, int(stream.size)),
        mode="+".join(_MODE_NAMES.get(int(m), str(m)) for m in segments.modes),
    )


def with_codewords(symbol: QRSymbol, data_codewords, *, mask: int | None = None) -> QRSymbol:
    """The same symbol with other data codewords and/or another mask.

    The EC codewords are recomputed; function modules (format information for the
    new mask included) come from segno's symbol for that mask.

    Parameters
    ----------
    symbol : QRSymbol
    data_codewords : sequence of (n_data,) int in [0, 255], one per block
        The new data codewords; only the padding ones (see
        :meth:`QRSymbol.free_codewords`) may differ if the payload is to stay the same.
    mask : int in [0, 7], optional
        The new mask; the symbol's own if None.

    Returns
    -------
    QRSymbol
    """
    mask = symbol.mask if mask is None else _check_mask(mask)
    if len(data_codewords) != len(symbol.blocks):
        raise InputError(f"need data codewords for {len(symbol.blocks)} blocks, got {len(data_codewords)}")
    codewords = []
    for k, (b, data) in enumerate(zip(symbol.blocks, data_codewords)):
        data = np.asarray(data)
        if data.shape != (b.n_data,) or np.any(data < 0) or np.any(data > 255):
            raise InputError(f"block {k} needs {b.n_data} data codewords in [0, 255], got shape {data.shape}")
        data = data.astype(np.uint8)
        codewords.append(_frozen(np.concatenate([data, ec_codewords(data, b.n_ec)])))
    if mask == symbol.mask:
        base = symbol.matrix
    else:
        base = encode(symbol.payload, version=symbol.version, ecc=symbol.ecc, mask=mask).matrix
    matrix = _place(base, symbol.version, symbol.ecc, mask, codewords)
    return QRSymbol(
        payload=symbol.payload,
        version=symbol.version,
        ecc=symbol.ecc,
        mask=mask,
        matrix=_frozen(matrix),
        function_mask=symbol.function_mask,
        codeword_map=symbol.codeword_map,
        blocks=symbol.blocks,
        codewords=tuple(codewords),
        n_fixed_data=symbol.n_fixed_data,
        mode=symbol.mode,
    )


def to_image(matrix, *, module_px: int = IMAGE_MODULE_PX, quiet_zone: int = IMAGE_QUIET_ZONE) -> np.ndarray:
    """A clean binary image of a symbol for decoders.

    Parameters
    ----------
    matrix : (h, w) bool
        True = dark.
    module_px : int >= 1
        Pixels per module.
    quiet_zone : int >= 0
        White modules around the symbol.

    Returns
    -------
    (module_px * (h + 2 q), module_px * (w + 2 q)) uint8
        Grayscale, 0 = dark, 255 = light (binary, so sRGB and linear agree).
    """
    module_px = check_positive_int(module_px, "module_px")
    if isinstance(quiet_zone, bool) or not isinstance(quiet_zone, (int, np.integer)) or quiet_zone < 0:
        raise InputError(f"quiet_zone must be an integer >= 0, got {quiet_zone!r}")
    m = np.asarray(matrix, dtype=bool)
    if m.ndim != 2:
        raise InputError(f"matrix must be 2-d, got shape {m.shape}")
    padded = np.pad(m, quiet_zone, constant_values=False)
    img = np.where(padded, 0, 255).astype(np.uint8)
    return np.repeat(np.repeat(img, module_px, axis=0), module_px, axis=1)
