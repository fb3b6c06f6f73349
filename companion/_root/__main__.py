"""``python -m paddypilot`` is the ``paddypilot`` command."""

from paddypilot.companion.cli import main

raise SystemExit(main())
