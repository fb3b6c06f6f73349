"""``python -m paddypilot.companion`` is the ``paddypilot`` command too."""

from paddypilot.companion.cli import main

raise SystemExit(main())
