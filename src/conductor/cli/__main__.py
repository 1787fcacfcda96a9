"""``python -m conductor.cli``: the ``conductor`` command (the service launcher uses it)."""

from conductor.cli import main

raise SystemExit(main())
