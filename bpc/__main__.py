"""`python -m bpc`: the CLI.

`python -m` puts the working folder first on sys.path, so a `torch.py` or `rich.py` lying there would
be imported in place of bpc's dependencies; bpc itself is already imported by then, so the entry is
dropped before anything else is (the `bpc` console script never adds it)."""

import os
import sys

if sys.path and sys.path[0] in ("", os.getcwd()):
    del sys.path[0]

from .cli import main  # noqa: E402

sys.exit(main())
