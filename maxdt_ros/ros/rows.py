"""A row of the suite's table as a graph runs it: its transfer config and where its χ_S comes from.

The in-process suite (:func:`maxdt_ros.experiments.suite.run_seed`) runs every row of a scenario;
a graph run runs one row in its target learner (``row`` of the graph experiment file and of the
learner node) and, with ``control: true``, the control row beside it. The row's line 8 comes from
:func:`maxdt_ros.experiments.suite.row_config` (one definition for both); this module only says
which mapping the row uses:

``""``
    the scenario's ``transfer`` block as written (the row of its default aligner).
``transfer`` (the default row), ``paper`` (UMA), ``<aligner>``, ``mapped_<aligner>``
    the alignment node aligns with that aligner (``mapped_*``: zero-shot hand-over, no line-8 PG).
``control``, ``source_as_is``
    χ_S = 0 (``source_as_is`` runs π*_S as it is: the mapping is not used).
``oracle``, ``mapped_oracle``
    the scenario's hand-made reference mapping.
a row of the scenario's ``mapping_files`` (or ``mapped_<that row>``)
    that InterStateMapping file.

The PG baselines (``random``, ``zero``) are the baseline learner's (``baseline_init``);
``budget_matched``, the model-based rows and ``ideal`` have no graph path.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

__all__ = ["GraphRow", "resolve_row", "GIVEN"]

#: the mappings a row can be given instead of aligning (the alignment node's ``mapping_file``)
GIVEN = ("oracle", "control")


@dataclass
class GraphRow:
    """What a graph needs to run a row: its name, transfer config, and mapping (``""``: aligned by
    the alignment node with ``cfg.aligner``; ``oracle`` / ``control``; else an InterStateMapping file)."""

    name: str
    cfg: object  # TransferConfig
    mapping: str = ""

    @property
    def given(self) -> bool:
        """χ_S is given (no alignment, no alignment traces needed)."""
        return bool(self.mapping)


def resolve_row(sc, row: str) -> GraphRow:
    """The :class:`GraphRow` of ``row`` for scenario ``sc`` (ValueError naming the graph rows)."""
    from ..experiments import suite

    cfg = sc.transfer
    if not row:
        return GraphRow("", cfg, "")
    base = row[len("mapped_"):] if row.startswith("mapped_") else row
    if row in suite.NO_GRAPH_ROWS or (row.startswith("mapped_") and base in (
            "control", "source_as_is", suite.DEFAULT_ROW, suite.PAPER_ROW, "ideal")):
        raise ValueError(f"row {row!r} has no graph path (the PG baselines are the baseline learner's: "
                         f"baseline_init random | zero; model_lqr, model_arx and ideal are in-process only); graph rows: {', '.join(graph_rows(sc))}")
    cfg = suite.row_config(sc, cfg, row)
    if base in ("control", "source_as_is"):
        return GraphRow(row, cfg, "control")
    if base == "oracle":
        suite.oracle_mapping(sc, sc.source.build(), sc.target.build())  # a cross-domain scenario needs one
        return GraphRow(row, cfg, "oracle")
    if base in sc.mapping_files:
        return GraphRow(row, cfg, str(sc.mapping_files[base]))
    if base == suite.DEFAULT_ROW:
        return GraphRow(row, cfg, "")
    try:
        name = suite._aligner_of(base, cfg)
    except Exception:  # noqa: BLE001 - ConfigError: say what a graph can run
        raise ValueError(f"unknown row {row!r}; graph rows: {', '.join(graph_rows(sc))}") from None
    if name != cfg.aligner["name"]:
        cfg = replace(cfg, aligner={"name": name, **sc.aligners.get(name, {})})
    return GraphRow(row, cfg, "")


def graph_rows(sc) -> list[str]:
    """The rows of ``sc``'s table that a graph can run."""
    from ..experiments import suite

    return [r for r in sc.row_names() if r not in suite.NO_GRAPH_ROWS]
