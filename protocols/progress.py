"""Progress of a long command on stderr: its stages on one tqdm line, the depth loop's iterations.

The library reports and draws nothing: :func:`carve.carving.carve` calls a ``stage``
callback as each stage starts and a ``progress`` callback with each depth-loop iteration;
:class:`StageBar` renders both. It is quiet when disabled (``--json``) or when stderr is
not a terminal, so logs and pipes get no carriage returns.
"""

from __future__ import annotations

import sys
from typing import IO, Sequence

__all__ = ["CARVE_STAGE_LABELS", "StageBar"]

#: How the stages of :func:`carve.carving.carve` (:data:`carve.carving.CARVE_STAGES`) are named
#: on the progress line.
CARVE_STAGE_LABELS = {
    "qr": "encode",
    "surface": "surface projection",
    "modules": "module optimization",
    "depths": "depth loop (pockets cut and simulated)",
}


class StageBar:
    """One progress line over named stages: ``[3/9] depth loop ... [00:04], iteration 4: mean 2.1 mm ...``.

    Parameters
    ----------
    stages : sequence of str
        Labels of the stages, in the order they run.
    enabled : bool
        False draws nothing (e.g. under ``--json``).
    file : text stream, optional
        Where to draw (default stderr); drawn only when it is a terminal, unless ``force``.
    force : bool
        Draw even when ``file`` is not a terminal (tests).
    """

    def __init__(self, stages: Sequence[str], *, enabled: bool = True, file: IO[str] | None = None,
                 force: bool = False):
        from tqdm import tqdm

        self.stages = list(stages)
        file = sys.stderr if file is None else file
        shown = enabled and (force or (hasattr(file, "isatty") and file.isatty()))
        self._bar = tqdm(total=len(self.stages), file=file, disable=not shown, leave=False, dynamic_ncols=True,
                         bar_format="{desc} [{elapsed}]{postfix}")
        self._current: str | None = None
        self._done = 0

    def __enter__(self) -> "StageBar":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def stage(self, label: str) -> None:
        """Stage ``label`` starts (the one before it is done)."""
        if self._current is not None:
            self._done += 1
            self._bar.update(1)
        self._current = label
        self._bar.set_postfix_str("", refresh=False)
        self._bar.set_description_str(f"[{min(self._done + 1, len(self.stages))}/{len(self.stages)}] {label}")

    def library_stage(self, name: str) -> None:
        """A stage of :func:`carve.carving.carve` by its name there ('qr', 'modules', ...)."""
        self.stage(CARVE_STAGE_LABELS.get(name, name))

    def iteration(self, it) -> None:
        """A depth-loop iteration (:class:`carve.depth.DepthIteration`)."""
        self._bar.set_postfix_str(
            f"iteration {it.index + 1}: mean {it.mean_depth_mm:.2f} mm, {it.n_failing} failing, SC {it.sc:.3f}"
        )

    def write(self, text: str) -> None:
        """Print a line on stdout without breaking the progress line."""
        self._bar.write(text, file=sys.stdout)

    def close(self) -> None:
        self._bar.close()
