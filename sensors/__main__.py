"""`python -m sensors ...`: the `sensors` console script (sensors.cli)."""

from sensors.cli import main

raise SystemExit(main())
