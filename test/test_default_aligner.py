"""One default aligner (issue 24 item 6): wherever nothing names an aligner, the package uses
:data:`maxdt_ros.core.align.DEFAULT_ALIGNER`: the core's ``TransferConfig``, a scenario file
without ``transfer.aligner``, ``maxdt align`` (with and without ``--config``) and the alignment
node's declared ``aligner`` parameter. The paper's UMA stays available by name."""

from __future__ import annotations

import pytest
import yaml

from doc_pages import REPO
from maxdt_ros.cli import build_parser
from maxdt_ros.cli.align import _transfer_config
from maxdt_ros.core.align import DEFAULT_ALIGNER, aligner_names
from maxdt_ros.core.transfer import TransferConfig, aligner_spec

BAGS = ["align", "--source-bag", "s", "--target-bag", "t", "--out", "o.npz"]


def _cli_aligner(*extra: str) -> dict:
    return _transfer_config(build_parser().parse_args([*BAGS, *extra])).aligner


def test_the_default_is_a_registered_aligner_and_not_the_papers():
    assert DEFAULT_ALIGNER in aligner_names() and "uma" in aligner_names()
    assert DEFAULT_ALIGNER == "dynamics"


def test_core_node_and_cli_defaults_are_the_one_name():
    from maxdt_ros.ros.nodes.alignment_params import PARAMETERS

    node_default = {p.name: p.default for p in PARAMETERS}["aligner"]
    core_default = TransferConfig().aligner
    cli_default = _cli_aligner()
    assert core_default == {"name": DEFAULT_ALIGNER}
    assert node_default == DEFAULT_ALIGNER
    assert cli_default == {"name": DEFAULT_ALIGNER}
    # --aligner-params alone: parameters of the default aligner
    assert _cli_aligner("--aligner-params", "{region: 3.0}") == {"name": DEFAULT_ALIGNER, "region": 3.0}
    # the CLI's help (which may not import the core) names the same default
    align = build_parser()._subparsers._group_actions[0].choices["align"]
    helps = {a.dest: a.help for a in align._actions}
    assert helps["aligner"].startswith(f"aligner of core.align: {DEFAULT_ALIGNER} (the default")


def test_the_node_builds_the_default_aligners_config():
    pytest.importorskip("rclpy")
    from maxdt_ros.ros.nodes.alignment import transfer_config
    from maxdt_ros.ros.nodes.alignment_params import PARAMETERS

    cfg = transfer_config({p.name: p.default for p in PARAMETERS})
    assert cfg.aligner == {"name": DEFAULT_ALIGNER} and aligner_spec(cfg) == (DEFAULT_ALIGNER, {})


def test_a_file_without_transfer_aligner_means_the_default_in_the_cli_and_the_suite(tmp_path):
    from maxdt_ros.experiments.suite import load_scenario

    doc = yaml.safe_load((REPO / "config" / "experiments" / "sm_to_sm.yaml").read_text())
    doc["transfer"].pop("aligner")
    path = tmp_path / "sm_to_sm_unnamed.yaml"
    path.write_text(yaml.safe_dump(doc))
    assert load_scenario(str(path)).transfer.aligner == {"name": DEFAULT_ALIGNER}
    assert _cli_aligner("--config", str(path)) == {"name": DEFAULT_ALIGNER}
    # UMA's flags with the default aligner are refused, naming the way to UMA
    with pytest.raises(ValueError, match=f"the aligner is {DEFAULT_ALIGNER} \\(--config\\): add --aligner uma"):
        _cli_aligner("--config", str(path), "--k", "3")


def test_uma_by_name_everywhere():
    """Named, UMA is what it was: its parameters from the UMA fields, in the core, the CLI and the node."""
    assert aligner_spec(TransferConfig(aligner="uma", k=3))[0] == "uma"
    assert aligner_spec(TransferConfig(aligner="uma", k=3))[1]["k"] == 3
    cfg = _transfer_config(build_parser().parse_args([*BAGS, "--aligner", "uma", "--k", "3", "--mu", "2"]))
    assert cfg.aligner == {"name": "uma"} and (cfg.k, cfg.mu) == (3, 2.0)
    pytest.importorskip("rclpy")
    from maxdt_ros.ros.nodes.alignment import transfer_config
    from maxdt_ros.ros.nodes.alignment_params import PARAMETERS

    node = transfer_config({**{p.name: p.default for p in PARAMETERS}, "aligner": "uma", "k": 3})
    assert aligner_spec(node) == aligner_spec(TransferConfig(aligner="uma", k=3))
