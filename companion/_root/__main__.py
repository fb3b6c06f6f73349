"""``python -m paddypilot`` is the ``paddypilot`` command."""

from paddypilot.companion.desk.cli import main

raise SystemExit(main())
