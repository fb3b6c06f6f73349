"""``python -m companion`` is the ``paddypilot`` command."""

from companion.cli import main

raise SystemExit(main())
