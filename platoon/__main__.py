"""``python -m platoon``: see ``platoon.cli``."""

from platoon.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
