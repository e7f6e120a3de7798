"""``python -m jaxves``: the jaxves command line (see jaxves.cli)."""
from .cli import main

if __name__ == "__main__":
    raise SystemExit(main())
