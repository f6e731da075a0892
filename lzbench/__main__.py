"""`python -m lzbench` (and `torchrun -m lzbench train ...`) runs the `lzbench` command."""

import sys

from lzbench.cli import main

sys.exit(main())
