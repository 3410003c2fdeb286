#!/usr/bin/env python
"""`python record.py ARGS` from a clone runs `tempo-record ARGS` (tempo_cli/record.py, where its --help lives)."""

import sys

from tempo_cli.record import main

if __name__ == "__main__":
    sys.exit(main())
