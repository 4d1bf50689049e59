"""``python -m blockflow``: the command line (see :mod:`blockflow.io.cli`)."""

from blockflow.io.cli import main

raise SystemExit(main())
