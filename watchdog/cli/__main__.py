"""``python -m watchdog.cli``."""

from watchdog.cli.app import main

raise SystemExit(main())
