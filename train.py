#!/usr/bin/env python
"""`python train.py ARGS` from a clone runs `tempo-train ARGS` (tempo_cli/train.py, where its --help lives)."""

import sys

from tempo_cli.train import main

if __name__ == "__main__":
    sys.exit(main())
