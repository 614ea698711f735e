"""QR symbol and module optimization: time, and what the optimization buys.

Three tables (``python -m bench.bench_qr``, or ``python -m bench qr``):

- ``timing``: :func:`carve.qr.encode` and :func:`carve.modules.optimize` (proxy
  model, all steps; default codeword search and the paper's module search) for
  versions 4, 10 and 20 at level M, payloads of about 90% of
  the version's byte capacity, as ratios against ``segno.make`` of the same payload
  (mask chosen by segno) measured in the same run; best of ``REPEATS``.
- ``figures``: the Version-4 code of the note on a flat plate, 1.2 mm modules,
  pockets 1 mm deep: black blobs (4-connected) and mean AO of the black modules
  (:class:`carve.modules.AOModel`, 5 x 5 samples a module, 256 rays) after each step,
  for the paper's flips alone and for mask + padding + flips; decode check.
- ``decoders``: read rates of clean binary images of original and optimized codes
  over versions and levels, for every decoder of :mod:`carve.decoders`
  (reported, not asserted: OpenCV's detectors miss some clean codes).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import numpy as np

from carve.modules import STEPS, AOModel, NeighbourhoodModel, optimize
from carve.qr import encode, max_payload_length, to_image

__all__ = ["TimingRow", "timing", "figures", "decoder_rates", "run"]

TIMING_VERSIONS = (4, 10, 20)
TIMING_ECC = "M"
FILL = 0.9
REPEATS = 2
V4_PAYLOAD = "https://example.org/shadowqr/carved-not-printed/v4"  # 50 bytes: Version 4 at M
V4_ECC = "M"
DEPTH_MM = 1.0
MODULE_MM = 1.2
AO_RAYS = 256
DECODER_VERSIONS = (1, 2, 3, 4, 5, 6, 8, 10)
SEED = 0


def _payload(version: int, ecc: str, fill: float = FILL, seed: int = SEED) -> str:
    rng = np.random.default_rng(seed + version)
    n = max(1, int(fill * max_payload_length(version, ecc, "byte")))
    base = "https://example.org/"
    tail = "".join(rng.choice(list("abcdefghijklmnopqrstuvwxyz0123456789"), n))
    return (base + tail)[:n] if n > len(base) + 2 else tail


@dataclass(frozen=True)
class TimingRow:
    version: int
    ecc: str
    payload_bytes: int
    segno_s: float
    encode_s: float
    optimize_s: float
    flips: int
    optimize_module_s: float
    flips_module: int


def _best(fn, repeats: int = REPEATS) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def timing(versions=TIMING_VERSIONS, ecc: str = TIMING_ECC) -> list[TimingRow]:
    import segno

    proxy = NeighbourhoodModel()
    rows = []
    for v in versions:
        payload = _payload(v, ecc)
        t_segno, _ = _best(lambda: segno.make(payload, error=ecc, version=v, micro=False, boost_error=False))
        t_enc, sym = _best(lambda: encode(payload, version=v, ecc=ecc))
        t_opt, res = _best(lambda: optimize(sym, proxy))
        t_mod, res_mod = _best(lambda: optimize(sym, proxy, search="module"))
        rows.append(TimingRow(v, ecc, len(payload), t_segno, t_enc, t_opt, len(res.flipped), t_mod,
                              len(res_mod.flipped)))
    return rows


def _decodes(matrix) -> dict[str, bool]:
    from carve.decoders import available_decoders, decode

    img = to_image(matrix)
    return {name: decode(img, name).text for name in available_decoders()}


def figures(rays: int = AO_RAYS) -> list[tuple]:
    """Rows (variant, step, n_black, n_blobs, mean blob, max blob, isolated, mean black AO, mean black data AO,
    codewords spent, E_m), and per variant a row (variant, 'decoded by', decoders)."""
    sym = encode(V4_PAYLOAD, ecc=V4_ECC)
    if sym.version != 4:  # pragma: no cover - payload constant
        raise RuntimeError(f"the figure payload made version {sym.version}, not 4")
    proxy = NeighbourhoodModel()
    ao = AOModel(depth=DEPTH_MM, module=MODULE_MM, n_rays=rays)
    rows = []
    for variant, steps, lam, search in (
        ("paper: module flips", ("flips",), 0.1, "module"),
        ("codeword flips", ("flips",), 0.1, "codeword"),
        ("mask+padding+module flips", STEPS, 0.1, "module"),
        ("all, default", STEPS, 0.1, "codeword"),
        ("all, lam 0.02", STEPS, 0.02, "codeword"),
        ("all, lam 0 (whole budget less reserve)", STEPS, 0.0, "codeword"),
    ):
        res = optimize(sym, proxy, steps=steps, lam=lam, search=search)
        for st in res.stages:
            if variant != "paper: module flips" and (st.step == "original" or
                                                      (st.step in ("mask", "padding") and "default" not in variant)):
                continue
            m = st.matrix
            values = ao(m)
            mean_ao = float(values[m].mean())
            data_ao = float(values[m & (sym.codeword_map[..., 0] >= 0)].mean())
            b = st.blobs
            rows.append((variant, st.step, b.n_black, b.n_blobs, b.mean_size, b.max_size, b.n_isolated, mean_ao,
                         data_ao, sum(st.errors), st.energy))
        rows.append((variant, "decoded by", ", ".join(k for k, t in _decodes(res.matrix).items() if t == V4_PAYLOAD)))
    return rows



def decoder_rates(versions=DECODER_VERSIONS) -> dict[str, tuple[int, int, int]]:
    """decoder -> (codes, originals read, optimized read), over versions x levels."""
    proxy = NeighbourhoodModel()
    counts: dict[str, list[int]] = {}
    for v in versions:
        for i, ecc in enumerate("LMQH"):
            payload = _payload(v, ecc, fill=0.6, seed=SEED + 100 * i)
            sym = encode(payload, version=v, ecc=ecc)
            res = optimize(sym, proxy)
            for name, text in _decodes(sym.matrix).items():
                counts.setdefault(name, [0, 0, 0])
                counts[name][0] += 1
                counts[name][1] += text == payload
            for name, text in _decodes(res.matrix).items():
                counts[name][2] += text == payload
    return {k: tuple(v) for k, v in counts.items()}


def run(full: bool = False) -> None:
    print("timing (best of %d; ratio = time / segno.make of the same payload)" % REPEATS)
    print("| version | bytes | segno.make s | encode s | x segno | optimize s | x segno | flips "
          "| optimize search=module s | x segno | flips |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in timing():
        print(f"| {r.version}-{r.ecc} | {r.payload_bytes} | {r.segno_s:.4f} | {r.encode_s:.4f} | "
              f"{r.encode_s / r.segno_s:.2f} | {r.optimize_s:.3f} | {r.optimize_s / r.segno_s:.1f} | {r.flips} | "
              f"{r.optimize_module_s:.3f} | {r.optimize_module_s / r.segno_s:.1f} | {r.flips_module} |")
    print()
    print(f"figures: Version 4-{V4_ECC}, {MODULE_MM} mm modules, {DEPTH_MM} mm pockets, flat plate, "
          f"AO 5x5 samples x {AO_RAYS} rays")
    print("| variant | step | black | blobs | mean blob | max blob | isolated | mean black AO | black data AO "
          "| codewords spent | E_m (white ref, proxy) |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for row in figures():
        if len(row) == 3:
            print(f"| {row[0]} | {row[1]} | {row[2]} |")
        else:
            v, s, nb, nbl, mean, mx, iso, ao, dao, spent, e = row
            print(f"| {v} | {s} | {nb} | {nbl} | {mean:.2f} | {mx} | {iso} | {ao:.3f} | {dao:.3f} | {spent} "
                  f"| {e:.4f} |")
    print()
    versions = DECODER_VERSIONS if full else DECODER_VERSIONS[:5]
    rates = decoder_rates(versions)
    print(f"decoders on clean images (versions {versions} x L/M/Q/H, 60% filled): read / codes")
    print("| decoder | original | optimized |")
    print("|---|---:|---:|")
    for name, (n, a, b) in rates.items():
        print(f"| {name} | {a}/{n} | {b}/{n} |")


if __name__ == "__main__":  # pragma: no cover
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--full", action="store_true", help="decoder rates over more versions")
    run(parser.parse_args().full)
