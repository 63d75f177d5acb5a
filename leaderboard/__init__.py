"""Leaderboards from result records: one long frame, one aggregation, tables, figures, exports."""

from egotraj_bench.leaderboard.aggregate import AggregationError, aggregate, long_frame
from egotraj_bench.leaderboard.readme import update as update_readme
from egotraj_bench.leaderboard.render import (
    export_main,
    k_table,
    load_records,
    load_results,
    main_table,
    records_to_frame,
    render,
    runs,
    strata_table,
    write,
)

__all__ = [
    "AggregationError",
    "aggregate",
    "export_main",
    "k_table",
    "load_records",
    "load_results",
    "long_frame",
    "main_table",
    "records_to_frame",
    "render",
    "runs",
    "strata_table",
    "update_readme",
    "write",
]
