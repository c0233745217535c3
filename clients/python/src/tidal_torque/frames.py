"""The result routes' JSON as tidy pandas DataFrames: one row per table row, halo or bin."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import pandas as pd

#: The columns of a Table 1 or Table 2 row (``TableRow`` in the API document), in order.
TABLE_COLUMNS = [
    "comparison",
    "method",
    "z",
    "z_pair",
    "stopping",
    "n",
    "mean",
    "p2_5",
    "p15_9",
    "p50",
    "p84_1",
    "p97_5",
    "scatter",
]

#: The columns of one correlation bin, in order (``CorrelationBin``).
BIN_COLUMNS = ["r_min", "r_max", "r", "pairs", "eta", "eta_error", "eta2", "eta2_error"]
#: What each row of :func:`correlation_frame` says of its set and its variant.
SET_COLUMNS = [
    "selection",
    "figure",
    "min_particles",
    "max_particles",
    "set_haloes",
    "smoothing_mass",
    "smoothing_radius",
]
VARIANT_COLUMNS = ["variant", "spins", "positions", "haloes"]

_AXES = ("x", "y", "z")


def table_frame(tables: dict[str, list[dict[str, Any]]]) -> pd.DataFrame:
    """Tables 1 and 2 in one long frame: a ``table`` column (``amplitude`` or ``angle``), then
    the row's own columns (:data:`TABLE_COLUMNS`)."""
    rows = [{"table": name, **row} for name, table in tables.items() for row in table]
    if not rows:
        return pd.DataFrame(columns=["table", *TABLE_COLUMNS])
    frame = pd.DataFrame(rows)
    known = [c for c in ["table", *TABLE_COLUMNS] if c in frame.columns]
    return frame[known + [c for c in frame.columns if c not in known]]


def flatten_halo(record: dict[str, Any]) -> dict[str, Any]:
    """One halo record as flat columns: nested objects joined with ``/`` (``l_true/z0``,
    ``ratio_select/tophat/t0``), and every 3-vector split into ``_x``, ``_y``, ``_z``
    (``q_bar_x``, ``l_true/z0_x``)."""
    flat: dict[str, Any] = {}

    def walk(prefix: str, value: Any) -> None:
        if isinstance(value, dict):
            for k, v in value.items():
                walk(f"{prefix}/{k}" if prefix else str(k), v)
        elif (
            isinstance(value, list)
            and len(value) == 3
            and all(isinstance(c, (int, float)) or c is None for c in value)
        ):
            for axis, c in zip(_AXES, value):
                flat[f"{prefix}_{axis}"] = c
        else:
            flat[prefix] = value

    walk("", record)
    return flat


def halo_frame(records: Iterable[dict[str, Any]]) -> pd.DataFrame:
    """Halo records (as the ``/haloes`` pages give them) as a frame, one row per halo, columns
    from :func:`flatten_halo` in the order they first appear."""
    return pd.DataFrame([flatten_halo(r) for r in records])


def correlation_frame(correlations: dict[str, Any]) -> pd.DataFrame:
    """The ``/correlations`` document as one row per (set, variant, bin).

    Each row carries its set's :data:`SET_COLUMNS` (the set's own ``haloes`` as
    ``set_haloes``), its variant's :data:`VARIANT_COLUMNS` (the variant's ``name`` as
    ``variant``) and the bin's :data:`BIN_COLUMNS` (only those present: with a ``statistic``
    only that statistic and its error).
    """
    rows = []
    present: list[str] = []
    for s in (correlations or {}).get("sets") or []:
        head = {
            "selection": s.get("selection"),
            "figure": s.get("figure"),
            "min_particles": s.get("min_particles"),
            "max_particles": s.get("max_particles"),
            "set_haloes": s.get("haloes"),
            "smoothing_mass": s.get("smoothing_mass"),
            "smoothing_radius": s.get("smoothing_radius"),
        }
        for v in s.get("variants") or []:
            variant = {
                "variant": v.get("name"),
                "spins": v.get("spins"),
                "positions": v.get("positions"),
                "haloes": v.get("haloes"),
            }
            for b in v.get("bins") or []:
                present.extend(k for k in b if k not in present)
                rows.append({**head, **variant, **b})
    bins = [c for c in BIN_COLUMNS if c in present or not rows]
    bins += [c for c in present if c not in BIN_COLUMNS]
    return pd.DataFrame(rows, columns=[*SET_COLUMNS, *VARIANT_COLUMNS, *bins])
