"""`python -m companion` is `trilha`."""

import sys

from companion.cli import main

if __name__ == "__main__":  # a spawned helper process (companion.outlier_process) imports this module again
    sys.exit(main())
