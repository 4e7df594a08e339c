"""``python -m multisinter``: the ``multisinter`` command."""

from multisinter.workflows.cli import main

raise SystemExit(main())
