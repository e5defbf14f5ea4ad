"""`python -m ridelog.cli`: the `ridelog` command."""

import sys

from ridelog.cli import main

sys.exit(main())
