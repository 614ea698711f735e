"""The annotated image: the symbol as measured, its modules classified, a legend and the grade."""

from __future__ import annotations

import numpy as np

from protocols.validate.geometry import RECTIFIED_MODULE_PX, RECTIFIED_QUIET_ZONE
from protocols.validate.results import Validation
from sim.color import to_uint8_srgb

__all__ = ["ANNOTATE_DARK", "ANNOTATE_LIGHT", "ANNOTATE_WRONG", "LEGEND_ROW_PX", "annotate"]

#: Annotation colours (RGB): modules read dark, read light, read wrong.
ANNOTATE_DARK = (40, 110, 255)
ANNOTATE_LIGHT = (255, 190, 0)
ANNOTATE_WRONG = (230, 20, 20)
#: Height of a legend row under the symbol (px).
LEGEND_ROW_PX = 18


def _legend(width: int, validation: Validation) -> np.ndarray:
    import cv2

    wrong = validation.n_wrong_modules
    rows = [
        (ANNOTATE_DARK, "dot", "read dark"),
        (ANNOTATE_LIGHT, "dot", "read light"),
        (ANNOTATE_WRONG, "box", f"wrong side of its threshold ({'-' if wrong is None else wrong})"),
        (None, None, f"grade {validation.notation} {validation.grade}"
                     + ("" if validation.grades is None else " - " + ", ".join(validation.grades.limited_by))),
    ]
    panel = np.full((LEGEND_ROW_PX * len(rows) + 4, width, 3), 255, dtype=np.uint8)
    for i, (colour, mark, label) in enumerate(rows):
        y = 4 + i * LEGEND_ROW_PX + LEGEND_ROW_PX // 2
        x_text = 6
        if mark == "dot":
            cv2.circle(panel, (10, y), 4, colour, -1)
            x_text = 22
        elif mark == "box":
            cv2.rectangle(panel, (5, y - 5), (15, y + 5), colour, 1)
            x_text = 22
        cv2.putText(panel, label[: max(8, width // 7)], (x_text, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.38,
                    (0, 0, 0), 1, cv2.LINE_AA)
    return panel


def annotate(validation: Validation) -> np.ndarray | None:
    """An image of the symbol as measured, its modules classified, with a legend.

    The symbol resampled on its module grid; each module gets a dot at its centre (blue
    read dark, amber read light); modules read on the wrong side of their threshold
    against the reference symbol are framed in red. Under it, a legend and the grade in
    ISO/IEC 15415 notation with the parameters that limit it.

    Parameters
    ----------
    validation : Validation

    Returns
    -------
    (H, W, 3) uint8, **RGB**, sRGB-encoded, or None when the symbol was not measured.
    """
    import cv2

    if validation.rectified is None or validation.matrix_read is None:
        return None
    rect = validation.rectified
    if validation.gray == "linear":
        base = to_uint8_srgb(np.clip(rect, 0, 1))
    else:
        base = np.rint(np.clip(rect, 0, 1) * 255).astype(np.uint8)
    out = np.ascontiguousarray(np.repeat(base[..., None], 3, axis=2))
    k, q = RECTIFIED_MODULE_PX, RECTIFIED_QUIET_ZONE
    n = validation.matrix_read.shape[0]
    wrong = validation.wrong_modules if validation.wrong_modules is not None else np.zeros((n, n), bool)
    radius = max(1, k // 5)
    for r in range(n):
        for c in range(n):
            cx, cy = (c + q) * k + k // 2, (r + q) * k + k // 2
            colour = ANNOTATE_DARK if validation.matrix_read[r, c] else ANNOTATE_LIGHT
            cv2.circle(out, (cx, cy), radius, colour, -1)
            if wrong[r, c]:
                x0, y0 = (c + q) * k, (r + q) * k
                cv2.rectangle(out, (x0, y0), (x0 + k - 1, y0 + k - 1), ANNOTATE_WRONG, 1)
    return np.vstack([out, _legend(out.shape[1], validation)])
