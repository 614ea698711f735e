"""Decode rates: each decoder alone against the validator with its retries.

Run ``python -m bench.bench_validate [--full]`` (or ``run()`` from ``bench/__main__.py``). On the
shared real photo sets (zxing-qrcode-1, zxing-qrcode-3; expected text in N.txt, read as
bytes and decoded as UTF-8: the payloads hold CR LF line ends) and on degraded variants
of them (downscaled, blurred, low contrast, noisy: where a scanner's retries matter, as
every decoder set reads the photos as given almost all), prints per set and variant:
photos read to the expected text by each decoder alone on the image as given, by any
decoder without retries, and by the validator (every decoder, then the retries of
:data:`protocols.validate.DEFAULT_RETRIES`), with the validator's time per photo as a
ratio to zxing-cpp's time alone in the same run. Degradations are seeded.
Skips, with a line saying so, where ``shared/`` is absent.

``--grades`` (or :func:`grades`) prints, per photo set, the validator's measured grades
instead: photos read, the grade histogram, the modules marked wrong (all of them and the
most on one photo) and which parameters limit the grades.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from carve.decoders import DEFAULT_DECODER, available_decoders
from protocols.validate import validate

__all__ = ["RateRow", "VARIANTS", "PHOTO_SETS", "run", "grades"]

SHARED = Path(__file__).resolve().parents[2] / "shared"
PHOTO_SETS = ("zxing-qrcode-1", "zxing-qrcode-3")
#: Seed of the noise variant.
SEED = 0


def _downscale(gray: np.ndarray, rng) -> np.ndarray:
    import cv2

    h, w = gray.shape
    return cv2.resize(gray, (max(1, int(w * 0.3)), max(1, int(h * 0.3))), interpolation=cv2.INTER_AREA)


def _blur(gray: np.ndarray, rng) -> np.ndarray:
    import cv2

    return cv2.GaussianBlur(gray, (0, 0), 3.0)


def _low_contrast(gray: np.ndarray, rng) -> np.ndarray:
    # 12 % of the range left, with a gradient of light across the image
    g = gray.astype(np.float64)
    ramp = np.linspace(0.0, 60.0, g.shape[1])[None, :]
    return np.clip(110 + 0.12 * (g - 128) + ramp, 0, 255).astype(np.uint8)


def _noisy(gray: np.ndarray, rng) -> np.ndarray:
    return np.clip(gray + rng.normal(0.0, 45.0, gray.shape), 0, 255).astype(np.uint8)


#: Variants of the default (quick) run; ``--full`` / ``run(full=True)`` runs all of VARIANTS.
QUICK_VARIANTS = ("as given", "downscaled x0.3", "contrast 12% + ramp")

#: Variant name -> degradation of an (H, W) uint8 gray photo (given a seeded generator).
VARIANTS: dict[str, Callable | None] = {
    "as given": None,
    "downscaled x0.3": _downscale,
    "blur sigma 3 px": _blur,
    "contrast 12% + ramp": _low_contrast,
    "noise sigma 45": _noisy,
}


@dataclass(frozen=True)
class RateRow:
    """One photo set and variant: photos read to the expected text."""

    photo_set: str
    variant: str
    photos: int
    per_decoder: dict  # decoder -> photos read alone, as given
    any_decoder: int  # by at least one decoder, no retries
    validator: int  # every decoder, then the retries
    read_by_retry: dict  # retry method -> photos first read by it
    validator_s_per_photo: float
    time_ratio: float  # validator time / zxing-cpp alone (s per photo)


def _load(folder: Path):
    from PIL import Image

    out = []
    for path in sorted(folder.glob("*.png")):
        with Image.open(path) as im:
            gray = np.asarray(im.convert("L"))
        out.append((path.name, gray, path.with_suffix(".txt").read_bytes().decode("utf-8")))
    return out


def run(shared: Path | None = None, variants: dict | None = None, full: bool = False) -> list[RateRow]:
    """Measure and print the decode-rate table; return its rows.

    The default run takes the :data:`QUICK_VARIANTS` (about a minute here); ``full``
    adds blur and noise, where failing photos go through every retry (about 5 min on
    2 shared cores).
    """
    folder = (shared or SHARED) / "photos"
    if not folder.is_dir():
        print(f"skipped: {folder} is absent")
        return []
    if variants is None:
        variants = VARIANTS if full else {k: VARIANTS[k] for k in QUICK_VARIANTS}
    names = available_decoders()
    rows = []
    for set_name in PHOTO_SETS:
        photos = _load(folder / set_name)
        for variant, degrade in variants.items():
            rng = np.random.default_rng(SEED)
            per = {n: 0 for n in names}
            any_count = val_count = 0
            by_retry: dict[str, int] = {}
            t_val = t_base = 0.0
            for _, gray, truth in photos:
                img = gray if degrade is None else degrade(gray, rng)
                t0 = time.perf_counter()
                v = validate(img, expected=truth, measure=False)
                t_val += time.perf_counter() - t0
                t_base += v.decodes[DEFAULT_DECODER].seconds if DEFAULT_DECODER in v.decodes else 0.0
                hits = [n for n, r in v.decodes.items() if r.text == truth]
                for n in hits:
                    per[n] += 1
                any_count += bool(hits)
                if v:
                    val_count += 1
                    if v.read_by.method != "original":
                        by_retry[v.read_by.method] = by_retry.get(v.read_by.method, 0) + 1
            n_photos = len(photos)
            rows.append(RateRow(set_name, variant, n_photos, per, any_count, val_count, by_retry,
                                t_val / n_photos, t_val / t_base if t_base > 0 else float("nan")))
    _print(rows, names)
    return rows


def _print(rows: list[RateRow], names) -> None:
    head = ["set", "variant", "n", *names, "any", "validator", "best single", "gain", "read by retry", "s/photo", "x zxing"]
    print("| " + " | ".join(head) + " |")
    print("|" + "|".join("---" if i < 2 else "---:" for i in range(len(head))) + "|")
    for r in rows:
        best = max(r.per_decoder.values()) if r.per_decoder else 0
        retry = ", ".join(f"{k} {v}" for k, v in sorted(r.read_by_retry.items(), key=lambda kv: -kv[1])) or "-"
        cells = [r.photo_set, r.variant, str(r.photos), *[str(r.per_decoder[n]) for n in names], str(r.any_decoder),
                 str(r.validator), str(best), f"{r.validator - best:+d}", retry, f"{r.validator_s_per_photo:.3f}",
                 f"{r.time_ratio:.1f}"]
        print("| " + " | ".join(cells) + " |")


def grades(shared: Path | None = None) -> dict:
    """Measure and print the validator's grades of the shared photo sets; return them by set."""
    from collections import Counter

    folder = (shared or SHARED) / "photos"
    if not folder.is_dir():
        print(f"skipped: {folder} is absent")
        return {}
    out = {}
    print("| set | n | read | A | B | C | D | F | wrong modules (max) | limited by |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    for set_name in PHOTO_SETS:
        photos = _load(folder / set_name)
        results = [validate(gray, expected=truth) for _, gray, truth in photos]
        hist = Counter(v.grade for v in results)
        wrong = [v.n_wrong_modules for v in results if v.n_wrong_modules is not None]
        limited = Counter(p for v in results if v.grades is not None and v.grade != "A" for p in v.grades.limited_by)
        out[set_name] = results
        print(f"| {set_name} | {len(photos)} | {sum(bool(v) for v in results)} | "
              + " | ".join(str(hist.get(g, 0)) for g in "ABCDF")
              + f" | {sum(wrong)} ({max(wrong, default=0)}) | "
              + ", ".join(f"{k} {n}" for k, n in limited.most_common()) + " |")
    return out


if __name__ == "__main__":  # pragma: no cover
    import sys

    if "--grades" in sys.argv[1:]:
        grades()
    else:
        run(full="--full" in sys.argv[1:])
