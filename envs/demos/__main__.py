"""``python -m envs.demos ...``: the recorder's command line (``envs.demos.cli``)."""

import sys

from envs.demos.cli import main

if __name__ == "__main__":
    sys.exit(main())
