"""One builder per document: every command that both writes a JSON document into its
output folder and prints one with ``--json`` writes and prints the same document, the
typed result's ``to_dict()``, field for field."""

import argparse
import json

import pytest
from conftest import mcstudy_in_process, small_scenario_text

from mcstudy.cli.main import build_parser

#: a small scenario whose truth differs from the filter's model (the truth's noise is
#: 2.5 times the filter's), so that ``run``'s document has its ``mismatch`` block
MISMATCHED = small_scenario_text("documents", """\
[montecarlo]
seeds = 3
master_seed = 5
grid_every_s = 120
chunk_size = 4
estimators = ["linear"]

[truth]
accel_noise_mgal_per_rthz = 25.0
""")

#: command -> (its arguments after the scenario, the JSON file it writes below the
#: working folder); each is as small as the command allows
COMMANDS = {
    "run": (["--seeds", "3", "--estimator", "linear", "--out", "mc", "--quiet"],
            "mc/summary.json"),
    "sweep": (["--set", "sensors.accel_noise_mgal_per_rthz=10", "--out", "sw", "--quiet"],
              "sw/summary.json"),
    "detection": (["--sources", "accel_noise_mgal_per_rthz", "--records", "2",
                   "--estimator", "linear", "--out", "det"], "det/detection.json"),
}

#: fields allowed to differ between the file and ``--json``, with the reason: none. The
#: command builds its document once (``to_dict()`` of its result) and both writes and
#: prints that object, so even ``run``'s ``wall_time_s`` is the same number in both.
MAY_DIFFER = {}


def _flags(parser):
    return {o for a in parser._actions for o in a.option_strings}


def _file_and_json_commands():
    """The commands with both ``--json`` and ``--out`` (an output folder). The other
    commands that write files write no JSON document: ``design --out-scenario`` a TOML
    scenario, ``estimate --report`` an HTML page, ``simulate`` a record and its sidecar
    (no ``--json``), ``report`` a whole report (no ``--json``)."""
    sub = next(a for a in build_parser()._actions
               if isinstance(a, argparse._SubParsersAction))
    return sorted(n for n, p in sub.choices.items() if {"--json", "--out"} <= _flags(p))


def test_every_command_writing_and_printing_a_document_is_compared():
    assert _file_and_json_commands() == sorted(COMMANDS)


@pytest.mark.parametrize("command", list(COMMANDS))
def test_written_document_is_the_json_document(command, tmp_path):
    args, written = COMMANDS[command]
    (tmp_path / "s.toml").write_text(MISMATCHED)
    proc = mcstudy_in_process(command, "s.toml", *args, "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    printed = json.loads(proc.stdout)
    saved = json.loads((tmp_path / written).read_text())
    skip = MAY_DIFFER.get(command, ())
    assert {k: v for k, v in saved.items() if k not in skip} == \
        {k: v for k, v in printed.items() if k not in skip}
    if command == "run":
        m = saved["mismatch"]
        assert m["truth"]["accel_noise_mgal_per_rthz"] == 25.0 and m["expected_anees"] > 23
