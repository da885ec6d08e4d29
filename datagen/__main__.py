"""`python -m datagen ...` is the `datagen` console script."""

import sys

from datagen.cli import main

sys.exit(main())
