"""`python -m maglev_hil ...`: the same entry as the `maglev-hil` script."""

from maglev_hil.cli import main

raise SystemExit(main())
