"""Progress bars that stay live on a terminal and do not flood a log file."""

from __future__ import annotations

import sys


def progress_bar(**options):
    """A tqdm bar: redrawn every 0.1 s on a terminal, every 30 s when stderr is a file or a pipe."""
    from tqdm import tqdm

    return tqdm(mininterval=0.1 if sys.stderr.isatty() else 30.0, dynamic_ncols=True, **options)
