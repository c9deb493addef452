"""`python -m companion` is `trilha`."""

import sys

from companion.cli import main

sys.exit(main())
