"""Decode rates and speed of every available decoder on the shared real photo sets.

Run ``python -m bench.bench_decoders`` (or ``run()`` from ``bench/__main__.py``). Prints
one row per photo set and decoder: photos read to the expected text, photos read to a
wrong text, decoder errors, mean milliseconds per photo, and that time as a ratio to
zxing-cpp's on the same set in the same run. Sets without expected text (the BoofCV
photos) count reads only. Skips, with a line saying so, where ``shared/`` is absent.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from carve.decoders import DEFAULT_DECODER, available_decoders, decode_all

__all__ = ["BenchRow", "PHOTO_SETS", "run"]

#: Shared data folder, beside the repository.
SHARED = Path(__file__).resolve().parents[2] / "shared"
#: Photo sets under ``shared/photos``: folder -> whether N.txt holds the expected text.
PHOTO_SETS = {"zxing-qrcode-1": True, "zxing-qrcode-3": True, "boofcv-data-example-qrcode": False}
#: Passes over each set; timings are the per-photo median over passes.
REPEATS = 3


@dataclass(frozen=True)
class BenchRow:
    """One decoder on one photo set."""

    photo_set: str
    decoder: str
    photos: int
    read: int  # any text (all of them for sets without expected text)
    correct: int | None  # read to the expected text; None where the set has none
    wrong: int | None
    errors: int
    ms_per_photo: float
    time_ratio: float  # ms_per_photo / the baseline decoder's on the same set


def _load(folder: Path, has_truth: bool) -> list[tuple[str, np.ndarray, str | None]]:
    from PIL import Image

    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in {".png", ".jpg", ".jpeg"})
    out = []
    for path in files:
        with Image.open(path) as im:
            rgb = np.asarray(im.convert("RGB"))
        # Bytes, not text mode: the expected payloads hold CR LF line ends.
        truth = path.with_suffix(".txt").read_bytes().decode("utf-8") if has_truth else None
        out.append((path.name, rgb, truth))
    return out


def run(shared: Path | None = None, repeats: int = REPEATS, baseline: str = DEFAULT_DECODER) -> list[BenchRow]:
    """Decode every shared photo set with every available decoder and print a table.

    Parameters
    ----------
    shared : Path, optional
        The shared data folder; default ``../shared`` beside the repository.
    repeats : int
        Passes over each set (timings are medians over passes; rates come from the first).
    baseline : str
        Decoder whose time per photo the others are divided by.

    Returns
    -------
    list of BenchRow
        Empty where no photo set is present.
    """
    photos_dir = (SHARED if shared is None else Path(shared)) / "photos"
    names = available_decoders()
    rows: list[BenchRow] = []
    for folder, has_truth in PHOTO_SETS.items():
        if not (photos_dir / folder).is_dir():
            print(f"bench_decoders: {photos_dir / folder} absent, skipped")
            continue
        photos = _load(photos_dir / folder, has_truth)
        seconds = {n: np.zeros((repeats, len(photos))) for n in names}
        first: dict[str, list] = {n: [] for n in names}
        for rep in range(repeats):
            for i, (_, rgb, _) in enumerate(photos):
                for name, result in decode_all(rgb, names).items():
                    seconds[name][rep, i] = result.seconds
                    if rep == 0:
                        first[name].append(result)
        ms = {n: 1e3 * float(np.median(seconds[n], axis=0).mean()) for n in names}
        base = ms.get(baseline, float("nan"))
        for name in names:
            results = first[name]
            truths = [t for _, _, t in photos]
            correct = sum(r.text == t for r, t in zip(results, truths)) if has_truth else None
            read = sum(bool(r) for r in results)
            rows.append(
                BenchRow(
                    photo_set=folder,
                    decoder=name,
                    photos=len(photos),
                    read=read,
                    correct=correct,
                    wrong=None if correct is None else read - correct,
                    errors=sum(r.error is not None for r in results),
                    ms_per_photo=ms[name],
                    time_ratio=ms[name] / base,
                )
            )
    _print(rows, baseline)
    return rows


def _print(rows: list[BenchRow], baseline: str) -> None:
    header = f"{'photo set':<28} {'decoder':<13} {'correct':>9} {'wrong':>5} {'read':>6} {'errors':>6} {'ms/photo':>9} {'x ' + baseline:>12}"
    print(header)
    print("-" * len(header))
    for r in rows:
        correct = "-" if r.correct is None else f"{r.correct}/{r.photos}"
        wrong = "-" if r.wrong is None else str(r.wrong)
        print(
            f"{r.photo_set:<28} {r.decoder:<13} {correct:>9} {wrong:>5} {r.read:>3}/{r.photos:<2} {r.errors:>6} "
            f"{r.ms_per_photo:>9.2f} {r.time_ratio:>12.2f}"
        )


if __name__ == "__main__":  # pragma: no cover
    run()
    sys.exit(0)
