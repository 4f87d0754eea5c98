"""Progress bars on stderr (tqdm), shown only when asked for and stderr is a terminal."""
from __future__ import annotations

import sys
from contextlib import contextmanager

from tqdm import tqdm


@contextmanager
def progress_bar(desc: str, unit: str, total: int | None, enabled: bool, **options):
    """A tqdm bar of ``total`` ``unit``s (None: a count without an end), closed on exit; ``options`` go to
    tqdm (``position``, ``leave``)."""
    bar = tqdm(total=total, unit=unit, desc=desc, disable=None if enabled else True, dynamic_ncols=True,
               file=sys.stderr, smoothing=0.1, **options)
    try:
        yield bar
    finally:
        bar.close()


def format_interval(seconds: float) -> str:
    """``seconds`` as tqdm writes a time: 05:07, 1:02:03."""
    return tqdm.format_interval(seconds)
