"""Markdown leaderboards from result records: load them, tabulate them, write one document."""

from egotraj_bench.leaderboard.render import (
    k_table,
    load_records,
    load_results,
    main_table,
    records_to_frame,
    render,
    strata_table,
    write,
)

__all__ = [
    "k_table",
    "load_records",
    "load_results",
    "main_table",
    "records_to_frame",
    "render",
    "strata_table",
    "write",
]
