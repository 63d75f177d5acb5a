"""Every Findings verdict of the v2 leaderboard next to the v1 one, and the rank agreement
(Kendall tau) of both with the paper (issue 42's closing note).

Read from the two committed documents, which the anchor tests keep equal to the rendering of
the committed records: `leaderboard/LEADERBOARD.md` (v2) and `leaderboard/history/LEADERBOARD.md`
(v1). Claims are matched by their statement and suite line (`3a`, `3b`: one per stand-in), so a
claim that only one board tests shows `-` on the other.

    python experiments/verdicts_v1_v2.py [--v2 PATH] [--v1 PATH]
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from egotraj_bench.leaderboard.findings import VERDICT_HEADER

BOARD = Path(__file__).resolve().parents[1] / "leaderboard"
FINDINGS = "## Findings"


def findings_rows(text: str) -> dict[tuple[str, str], tuple[str, str]]:
    """(claim, line) -> (suite, verdict) from a board's Findings table: `line` is "" for the
    claim's own line and the suite's letter (a, b) for the lines under it."""
    if FINDINGS not in text:
        return {}
    section = text.split(FINDINGS, 1)[1].split("\n## ", 1)[0]
    out: dict[tuple[str, str], tuple[str, str]] = {}
    claim = ""
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if not line.startswith("|") or len(cells) != len(VERDICT_HEADER) or not re.fullmatch(r"\d+[a-h]?", cells[0]):
            continue
        number, statement, _, suite, _, _, _, verdict = cells
        claim = statement or claim
        out[(claim, re.sub(r"^\d+", "", number))] = (suite, verdict.strip("*"))
    return out


def taus(text: str) -> list[str]:
    """The ranking claim's evidence lines: Kendall tau of each stand-in against the paper."""
    return [line.strip().lstrip("- ") for line in text.splitlines()
            if "Kendall tau" in line and line.lstrip().startswith("- ")]


def table(v1: str, v2: str) -> str:
    old, new = findings_rows(v1), findings_rows(v2)
    keys = list(dict.fromkeys([*new, *old]))
    lines = ["| claim | v1 suite | v1 verdict | v2 suite | v2 verdict | changed |", "|---|---|---|---|---|---|"]
    for claim, letter in keys:
        a, b = old.get((claim, letter), ("-", "-")), new.get((claim, letter), ("-", "-"))
        name = f"{claim} ({letter})" if letter else claim
        changed = "yes" if "-" not in (a[1], b[1]) and a[1] != b[1] else ""
        lines.append(f"| {name} | {a[0]} | {a[1]} | {b[0]} | {b[1]} | {changed} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--v2", type=Path, default=BOARD / "LEADERBOARD.md")
    parser.add_argument("--v1", type=Path, default=BOARD / "history" / "LEADERBOARD.md")
    args = parser.parse_args(argv)
    v1, v2 = args.v1.read_text(), args.v2.read_text()
    print(table(v1, v2))
    for name, text in (("v1", v1), ("v2", v2)):
        print(f"\nRank agreement with the paper, {name}:")
        print("\n".join(f"- {line}" for line in taus(text)) or "- none yet (no ranking finding on this board)")


if __name__ == "__main__":
    main()
