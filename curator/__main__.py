"""`python -m curator` is the same as the `amos-curator` command."""

import sys

from curator.cli.main import main

sys.exit(main())
