#!/usr/bin/env python
"""`python evaluate.py ARGS` from a clone runs `tempo-evaluate ARGS` (tempo_cli/evaluate.py, where its --help lives)."""

import sys

from tempo_cli.evaluate import main

if __name__ == "__main__":
    sys.exit(main())
