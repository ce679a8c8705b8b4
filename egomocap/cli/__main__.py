"""`python -m egomocap.cli`: the `egomocap` command, for processes that start it by module."""

import sys

from egomocap.cli import main

sys.exit(main())
