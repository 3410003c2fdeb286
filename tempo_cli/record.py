#!/usr/bin/env python
"""Record demonstrations on the CALVIN replica: ``python -m envs.demos`` plus policy-driven ("DAgger") play data.

    python record.py --scenes A B C --episodes 60 --out data/markov_abc_dagger --seed 21 --dagger \\
        --perturb-policy checkpoints/sft_markov_abc_bottleneck/policy.pt --expert markov --action-reference clamped \\
        --layout-obs
    python record.py --scenes D --episodes 100 --out data/play_d --seed 1          # = python -m envs.demos ...

The options are the recorder's (``python -m envs.demos --help`` describes the recording); this tool only adds the
policy loader that ``--perturb-policy`` needs: the benchmark (``envs/``) never imports the learning library, so the
saved policy (a VLAPolicy's policy.pt, or a TEMPO / FlowerRL .zip) is loaded here with
``tempo_sb3.policies.load_model``. With ``--perturb-policy POLICY``, a share ``--perturb-probability`` (0.5) of the
play segments is first driven by that policy for 10-60 steps, then the scripted expert takes over from where it left
the scene (``--perturb-no-prelude``: mid-skill). The recording's config keeps the first 16 hex digits of the policy
file's sha256, so rerunning the same command resumes and another policy file is refused.
"""

from __future__ import annotations

import sys


def main(argv=None) -> int:
    from envs.demos.cli import main as record_main
    from tempo_sb3.policies import load_model

    return record_main(argv, load_policy=load_model, prog="python record.py")


if __name__ == "__main__":
    sys.exit(main())
