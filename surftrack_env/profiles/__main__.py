"""Run the profiles CLI: ``python -m surftrack_env.profiles``."""

from .cli import main

raise SystemExit(main())
