"""`python -m ded.cli ...`, the same as the `ded` console script."""

import sys

from ded.cli import main

sys.exit(main())
