"""`python -m tinode.cli ...` (and `torchrun ... -m tinode.cli train ...`)."""

import sys

from .main import main

sys.exit(main())
