"""The timing tables: the paper's Table VI, every timed record, and the per-stage breakdown
(see lzbench.report.table_base; records over several seeds are pooled)."""

from __future__ import annotations

import math
from typing import Any

from lzbench.report.table_base import (
    NAN,
    PROPOSED,
    UNOPTIMISED_BACKEND,
    Table,
    backend_label,
    hardware_of,
    in_domain,
    make_table,
    num,
    paper_numbers,
    row_marks,
    seed_groups,
    stat_of,
    table_sort_key,
)
from lzbench.results import TIMING_ONLY, ResultSet, RunRecord

# ---- Table VI and timing ---------------------------------------------------------------------

T6_COLUMNS = [
    "Source",
    "Method",
    "Dataset",
    "Hardware",
    "Crop (ms)",
    "Network (ms)",
    "Inference (ms)",
    "Runtime (ms)",
    "Throughput (pts/s)",
    "Timed backend",
    "Unoptimised rate (Hz)",
    "Unoptimised backend",
    "Optimised rate (Hz)",
    "Optimised backend",
    "End-to-end (Hz)",
    "Data",
    "Scale",
]


def _speed(r: RunRecord) -> float:
    """Frames per second for picking the fastest backend: the processing rate, else (records that
    time the network alone) the network's rate."""
    for key in ("rate_hz", "network_hz"):
        if r.timing.get(key) is not None:
            return r.number("timing", key)
    ms = r.number("timing", "network_ms")
    return 1000.0 / ms if ms and not math.isnan(ms) else NAN


def table_vi(rs: ResultSet, method: str = PROPOSED) -> Table:
    """Per dataset and hardware: cropping, inference, runtime, throughput of the fastest backend, and
    the processing rate of `torch` (unoptimised) beside the fastest other backend (optimised)."""
    groups: dict[tuple[str, str, bool], list[RunRecord]] = {}
    for r in seed_groups(r for r in in_domain(rs.records) if r.method == method and r.timing):
        groups.setdefault((r.dataset, r.hardware, r.timing_only), []).append(r)
    rows = []
    for (dataset, _hardware, timing_only), recs in sorted(groups.items()):
        unopt = next((r for r in recs if r.backend == UNOPTIMISED_BACKEND), None)
        others = [r for r in recs if r.backend != UNOPTIMISED_BACKEND and not math.isnan(_speed(r))]
        # a full processing rate beats a network-only one: the two do not measure the same thing
        with_rate = [r for r in others if r.timing.get("rate_hz") is not None]
        opt = max(with_rate or others, key=_speed) if others else None
        shown = opt or unopt or recs[0]
        rows.append(
            {
                "Source": "lzbench timing-only" if timing_only else "lzbench",
                "Method": method,
                "Dataset": dataset,
                "Hardware": hardware_of(shown),
                "Crop (ms)": stat_of(shown, "timing", "crop_ms"),
                "Network (ms)": stat_of(shown, "timing", "network_ms"),
                "Inference (ms)": stat_of(shown, "timing", "inference_ms"),
                "Runtime (ms)": stat_of(shown, "timing", "runtime_ms"),
                "Throughput (pts/s)": stat_of(shown, "timing", "throughput_pts_s"),
                "Timed backend": shown.backend,
                "Unoptimised rate (Hz)": stat_of(unopt, "timing", "rate_hz") if unopt else NAN,
                "Unoptimised backend": unopt.backend if unopt else "—",
                "Optimised rate (Hz)": stat_of(opt, "timing", "rate_hz") if opt else NAN,
                "Optimised backend": opt.backend if opt else "—",
                "End-to-end (Hz)": stat_of(shown, "timing", "end_to_end_hz"),
                "Data": shown.data,
                "Scale": shown.scale,
                **row_marks(shown),
            }
        )
    pn = paper_numbers()
    for d, p in pn["table_vi"].items():
        rows.append(
            {
                "Source": "paper (real data)",
                "Method": method,
                "Dataset": d,
                "Hardware": "Jetson AGX Xavier",
                "Crop (ms)": num(p["crop_ms"]),
                "Network (ms)": NAN,
                "Inference (ms)": num(p["inference_ms"]),
                "Runtime (ms)": num(p["runtime_ms"]),
                "Throughput (pts/s)": num(p["throughput_pts_s"]),
                "Timed backend": "TensorRT",
                "Unoptimised rate (Hz)": num(p["unoptimised_rate_hz"]),
                "Unoptimised backend": "PyTorch",
                "Optimised rate (Hz)": num(p["optimised_rate_hz"]),
                "Optimised backend": "TensorRT",
                "End-to-end (Hz)": NAN,
                "Data": "real",
                "Scale": "paper",
            }
        )
    cap = (
        "Times of the fastest backend on each hardware (inference = network + re-projection; runtime = "
        "inference "
        "+ cropping; rate = 1 / mean runtime, eq. 8). Unoptimised = torch; optimised = the fastest other "
        "backend on the same hardware. The paper leaves the projection out of every figure; End-to-end "
        "(Hz) includes it. Timing-only records of `lzbench time` time the network alone, so only their "
        f"network column is filled. Paper: {pn['hardware']['table_vi']}."
    )
    fmts = {
        "Crop (ms)": ".4g",
        "Network (ms)": ".1f",
        "Inference (ms)": ".1f",
        "Runtime (ms)": ".1f",
        "Throughput (pts/s)": ",.1f",
        "Unoptimised rate (Hz)": ".3f",
        "Optimised rate (Hz)": ".3f",
        "End-to-end (Hz)": ".3f",
    }
    return make_table(
        "table6_timing",
        "Table VI: cropping, inference, runtime and processing rates",
        rows,
        T6_COLUMNS,
        cap,
        fmts,
        keys=["Source", "Dataset"],
    )


TIMING_FIELDS = {
    "crop_ms": "Crop (ms)",
    "projection_ms": "Projection (ms)",
    "network_ms": "Network (ms)",
    "network_hz": "Network (Hz)",
    "reprojection_ms": "Re-projection (ms)",
    "inference_ms": "Inference (ms)",
    "runtime_ms": "Runtime (ms)",
    "end_to_end_ms": "End-to-end (ms)",
    "p50_ms": "p50 (ms)",
    "p90_ms": "p90 (ms)",
    "p99_ms": "p99 (ms)",
    "throughput_pts_s": "Throughput (pts/s)",
    "rate_hz": "Rate (Hz)",
    "end_to_end_hz": "End-to-end (Hz)",
    "points_per_frame": "Points per frame",
    "frames": "Frames",
}


def record_kind(r: RunRecord) -> str:
    """What a record is, as the timing table says it: a record without metrics that `lzbench time`
    did not mark timing-only is a damaged benchmark record, and says so (build.untabulated)."""
    if not r.timing_only:
        return "benchmark"
    return "timing-only" if r.raw.get("kind") == TIMING_ONLY else "no metrics"


def table_timing(rs: ResultSet) -> Table:
    rows = []
    for r in sorted(seed_groups(r for r in in_domain(rs.records) if r.timing), key=table_sort_key):
        row: dict[str, Any] = {
            "Method": r.method,
            "Dataset": r.dataset,
            "Data": r.data,
            "Scale": r.scale,
            "Backend": backend_label(r),
            "Hardware": hardware_of(r),
            "Record": record_kind(r),
            **row_marks(r),
        }
        row.update({col: stat_of(r, "timing", key) for key, col in TIMING_FIELDS.items()})
        rows.append(row)
    cols = ["Method", "Dataset", "Backend", "Hardware", "Record", "Data", "Scale", *TIMING_FIELDS.values()]
    fmts = {c: ".2f" for c in TIMING_FIELDS.values() if c.endswith("(ms)")}
    fmts.update(
        {
            "Throughput (pts/s)": ",.0f",
            "Rate (Hz)": ".2f",
            "Network (Hz)": ".2f",
            "End-to-end (Hz)": ".2f",
            "Points per frame": ",.0f",
            "Frames": ".0f",
        }
    )
    return make_table(
        "timing_all",
        "Timing of every method, backend and hardware",
        rows,
        cols,
        "Every timed record, timing-only ones (from `lzbench time` on other machines) included; "
        "percentiles are of the runtime.",
        fmts,
        keys=["Method", "Dataset", "Backend"],
    )


# ---- where the time goes -------------------------------------------------------------------------

# Per-stage times of one frame (lzbench.timing): the pipeline stages, the sites if the record timed
# them, and the sums the paper reports. "sites_ms" is only shown when some record has it.
STAGE_FIELDS = {
    "crop_ms": "Crop (ms)",
    "projection_ms": "Projection (ms)",
    "network_ms": "Network (ms)",
    "reprojection_ms": "Re-projection (ms)",
    "sites_ms": "Sites (ms)",
    "inference_ms": "Inference (ms)",
    "end_to_end_ms": "End-to-end (ms)",
}
OPTIONAL_STAGES = ("sites_ms",)


def table_stages(rs: ResultSet) -> Table:
    """Per method and backend: mean time per frame of each stage, from each record's "timing"."""
    recs = sorted(seed_groups(r for r in in_domain(rs.records) if r.timing and not r.timing_only), key=table_sort_key)
    fields = {k: c for k, c in STAGE_FIELDS.items() if k not in OPTIONAL_STAGES or any(k in r.timing for r in recs)}
    rows = []
    for r in recs:
        row: dict[str, Any] = {
            "Method": r.method,
            "Dataset": r.dataset,
            "Data": r.data,
            "Scale": r.scale,
            "Backend": backend_label(r),
            **row_marks(r),
        }
        row.update({col: stat_of(r, "timing", key) for key, col in fields.items()})
        row["Throughput (pts/s)"] = stat_of(r, "timing", "throughput_pts_s")
        rows.append(row)
    cols = ["Method", "Dataset", "Data", "Scale", "Backend", *fields.values(), "Throughput (pts/s)"]
    fmts = {c: ".2f" for c in fields.values()}
    fmts["Throughput (pts/s)"] = ",.0f"
    return make_table(
        "timing_stages",
        "Where the time goes: per-stage times per method and backend",
        rows,
        cols,
        "Mean time per frame of each stage (lzbench.timing): cropping the map, projection and "
        "normalisation, the network (the only stage a backend replaces), re-projection to the points"
        + (", site selection" if "sites_ms" in fields else "")
        + "; inference = network + re-projection, end-to-end = every stage. Throughput = points / "
        "inference time (eq. 6). Methods without a network (the heuristic) time their work in the "
        "stages they have.",
        fmts,
        keys=["Method", "Dataset", "Backend"],
    )
