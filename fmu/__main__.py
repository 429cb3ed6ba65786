"""python -m fmu build|info|validate ... (the `soacosim fmu` command)."""

from .cli import main

raise SystemExit(main())
