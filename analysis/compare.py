"""Seeds side by side: CALVIN evaluation JSONs (``evaluate.py --json``) grouped by policy, mean ± std over seeds.

    python -m analysis.compare --group SFT runs/eval_sft_d1000.json \\
        --group "TEMPO 5:1" runs/table5/eval_default_tempo_s*.json \\
        --group FlowerRL runs/table5/eval_default_flower_rl_s*.json --markdown

Per group: SR1-SR5 averaged over its runs; Avg. Len. as mean ± sample std over the runs (ddof 1; tables in the
README made before 2026-12-23 give the population std) with the 95 % t-interval of the mean over runs, each run's
own value; and the standard error of one run's Avg. Len. from its chains' scores
(SR_k - SR_{k+1} is the share of chains scoring exactly k), which says how much of a gap between runs is chain noise.

Two runs on the same chains, chain by chain (``--pair A.json B.json``, repeatable): the mean of A's score minus B's
over the chains and its paired standard error. Both runs meet the same chains, so what a chain makes easy or hard
for both cancels, and the paired error is the smaller one when the runs agree chain by chain.

    python -m analysis.compare --pair results/post_training_default_recipe/eval_default_tempo_s3.json \\
        results/post_training_default_recipe/eval_default_flower_rl_s3.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
from scipy import stats
from rich.console import Console
from rich.table import Table

from envs.evaluation import CHAIN_LENGTH
from envs.files import atomic_write_json


def load_summary(path) -> dict:
    """One ``evaluate.py --json`` file, checked to be a CALVIN chain evaluation."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"evaluation file {path} does not exist")
    try:
        summary = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{path} is not JSON ({error})") from error
    if not isinstance(summary, dict) or not {"n_chains", "avg_len", "sr"} <= set(summary) \
            or len(summary["sr"]) != CHAIN_LENGTH:
        raise ValueError(f"{path} is not a CALVIN chain evaluation (expected n_chains, avg_len and {CHAIN_LENGTH} "
                         f"sr values, as evaluate.py --json writes)")
    return summary


def score_shares(sr) -> np.ndarray:
    """The share of chains scoring exactly 0, 1, ..., 5 from SR1-SR5."""
    at_least = np.array([1.0, *sr, 0.0])
    return at_least[:-1] - at_least[1:]


def avg_len_standard_error(summary: dict) -> float:
    """s.e. of Avg. Len. over the run's chains: sqrt(Var(score) / n_chains)."""
    shares, scores = score_shares(summary["sr"]), np.arange(CHAIN_LENGTH + 1)
    mean = float(shares @ scores)
    variance = max(float(shares @ scores**2) - mean**2, 0.0)
    return math.sqrt(variance / summary["n_chains"])


def seed_interval(values) -> tuple[float, float | None, float | None]:
    """Sample std over runs, and the 95 % t-interval of their mean (no bounds for a single run)."""
    values = np.asarray(values, dtype=float)
    if len(values) < 2:
        return 0.0, None, None
    std = float(values.std(ddof=1))
    half = float(stats.t.ppf(0.975, len(values) - 1)) * std / math.sqrt(len(values))
    return std, float(values.mean()) - half, float(values.mean()) + half


def group_row(name: str, summaries: list[dict]) -> dict:
    lengths = np.array([s["avg_len"] for s in summaries])
    std, low, high = seed_interval(lengths)
    return dict(name=name, runs=len(summaries), n_chains=summaries[0]["n_chains"],
                sr=np.mean([s["sr"] for s in summaries], axis=0).tolist(),
                avg_len=float(lengths.mean()), avg_len_std=std, avg_len_ci95=[low, high], avg_lens=lengths.tolist(),
                run_standard_error=float(np.mean([avg_len_standard_error(s) for s in summaries])))


def compare(groups: list[tuple[str, list]]) -> list[dict]:
    """``[(name, [json paths])]`` -> one row per group; every run must have the same number of chains."""
    loaded = [(name, [(Path(p), load_summary(p)) for p in paths]) for name, paths in groups]
    counts = {str(path): s["n_chains"] for _, runs in loaded for path, s in runs}
    if len(set(counts.values())) > 1:
        raise ValueError(f"runs evaluated on different numbers of chains cannot be compared: {counts}")
    return [group_row(name, [s for _, s in runs]) for name, runs in loaded]


def chain_scores(path, summary: dict) -> dict[int, int]:
    """{chain id: score} of one evaluation; older files (before per-chain scores were written) hold none."""
    if "chain_scores" not in summary or "chain_ids" not in summary:
        raise ValueError(f"{path} holds no per-chain scores (it was written before evaluate.py kept them); "
                         f"evaluate the model again to compare it chain by chain")
    return dict(zip(summary["chain_ids"], summary["chain_scores"]))


def paired_difference(path_a, path_b) -> dict:
    """Avg. Len. of A minus B over the chains both ran, with the paired and the unpaired standard error."""
    summaries = [load_summary(path) for path in (path_a, path_b)]
    scores_a, scores_b = (chain_scores(p, s) for p, s in zip((path_a, path_b), summaries))
    chain_sets = [(s.get("chains", "calvin"), s.get("validation_seed")) for s in summaries]
    if chain_sets[0] != chain_sets[1]:
        name = {("calvin", None): "CALVIN's chains"}
        a_set, b_set = (name.get(c, f"validation chains, seed {c[1]}") for c in chain_sets)
        raise ValueError(f"{path_a} ran {a_set} and {path_b} {b_set}: a paired comparison needs the same chains")
    if scores_a.keys() != scores_b.keys():
        raise ValueError(f"{path_a} and {path_b} ran different chains ({len(scores_a)} and {len(scores_b)}, "
                         f"{len(scores_a.keys() & scores_b.keys())} in common): a paired comparison needs the same")
    ids = sorted(scores_a)
    a = np.array([scores_a[i] for i in ids], dtype=float)
    b = np.array([scores_b[i] for i in ids], dtype=float)
    difference = a - b
    paired = float(difference.std(ddof=1) / math.sqrt(len(ids))) if len(ids) > 1 else float("nan")
    unpaired = math.hypot(*(avg_len_standard_error(s) for s in summaries))
    return dict(a=str(path_a), b=str(path_b), n_chains=len(ids), avg_len_a=float(a.mean()),
                avg_len_b=float(b.mean()), difference=float(difference.mean()), paired_standard_error=paired,
                unpaired_standard_error=unpaired, chains_a_better=int((difference > 0).sum()),
                chains_b_better=int((difference < 0).sum()))


PAIR_HEADERS = ["A", "B", "chains", "Avg. Len. A", "Avg. Len. B", "A − B", "paired s.e.", "unpaired s.e.",
                "chains A > B", "chains B > A"]


def _pair_cells(row: dict) -> list[str]:
    return [Path(row["a"]).name, Path(row["b"]).name, str(row["n_chains"]), f"{row['avg_len_a']:.3f}",
            f"{row['avg_len_b']:.3f}", f"{row['difference']:+.3f}", f"{row['paired_standard_error']:.3f}",
            f"{row['unpaired_standard_error']:.3f}", str(row["chains_a_better"]), str(row["chains_b_better"])]


def _cells(row: dict) -> list[str]:
    spread = f" ± {row['avg_len_std']:.3f}" if row["runs"] > 1 else ""
    low, high = row["avg_len_ci95"]
    interval = f"[{low:.3f}, {high:.3f}]" if row["runs"] > 1 else "–"
    each = ", ".join(f"{x:.3f}" for x in row["avg_lens"])
    return ([str(row["runs"])] + [f"{100 * s:.1f}%" for s in row["sr"]]
            + [f"{row['avg_len']:.3f}{spread}", interval, each, f"{row['run_standard_error']:.3f}"])


HEADERS = ["runs", *(f"SR{k}" for k in range(1, CHAIN_LENGTH + 1)), "Avg. Len. (± sample std)", "95 % interval",
           "each run", "s.e. of one run"]


def rich_table(rows: list[dict]) -> Table:
    table = Table(title=f"CALVIN long-horizon evaluation ({rows[0]['n_chains']} chains per run)")
    table.add_column("policy")
    for header in HEADERS:
        table.add_column(header, justify="right", style="bold" if header == "Avg. Len." else None)
    for row in rows:
        table.add_row(row["name"], *_cells(row))
    return table


def pair_table(rows: list[dict]) -> Table:
    table = Table(title="Two runs chain by chain")
    for header in PAIR_HEADERS:
        table.add_column(header, justify="left" if header in ("A", "B") else "right",
                         style="bold" if header == "A − B" else None)
    for row in rows:
        table.add_row(*_pair_cells(row))
    return table


def _markdown(headers: list[str], cell_rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|---" * len(headers) + "|"]
    lines += ["| " + " | ".join(cells) + " |" for cells in cell_rows]
    return "\n".join(lines)


def markdown_table(rows: list[dict]) -> str:
    return _markdown(["policy", *HEADERS], [[row["name"], *_cells(row)] for row in rows])


def pair_markdown_table(rows: list[dict]) -> str:
    return _markdown(PAIR_HEADERS, [_pair_cells(row) for row in rows])


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("--group", nargs="+", action="append", default=[], metavar=("NAME", "JSON"),
                        help="a row: its name, then one evaluate.py --json file per seed")
    parser.add_argument("--pair", nargs=2, action="append", default=[], type=Path, metavar=("A", "B"),
                        help="two evaluate.py --json files of the same chains, compared chain by chain")
    parser.add_argument("--markdown", action="store_true", help="print a Markdown table (for the README)")
    parser.add_argument("--json", type=Path, default=None,
                        help='write the rows here (with --pair: {"groups": rows, "pairs": pairs})')
    args = parser.parse_args(argv)
    if not args.group and not args.pair:
        parser.error("give at least one --group NAME JSON... or --pair A B")
    for group in args.group:
        if len(group) < 2:
            parser.error(f"--group {group[0]}: give the name, then at least one evaluation JSON")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        rows = compare([(group[0], group[1:]) for group in args.group])
        pairs = [paired_difference(a, b) for a, b in args.pair]
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    console = Console()
    if rows:
        console.print(rich_table(rows))
    if pairs:
        console.print(pair_table(pairs))
    if args.markdown:
        tables = ([markdown_table(rows)] if rows else []) + ([pair_markdown_table(pairs)] if pairs else [])
        print("\n\n".join(tables))
    if args.json is not None:
        atomic_write_json(args.json, rows if not pairs else {"groups": rows, "pairs": pairs})
    return 0


if __name__ == "__main__":
    sys.exit(main())
