"""``python -m dualarm``: the ``dualarm`` command."""

from dualarm.cli import main

raise SystemExit(main())
