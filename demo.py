#!/usr/bin/env python
"""`python demo.py ARGS` from a clone runs `tempo-demo ARGS` (tempo_cli/demo.py, where its --help lives)."""

import sys

from tempo_cli.demo import main

if __name__ == "__main__":
    sys.exit(main())
