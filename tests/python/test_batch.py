# SPDX-License-Identifier: Apache-2.0
"""The batch commands through Python: mlid aerodb over the 3 x 3 example grid and mlid gap
on the example airplane, each against the CLI's own output on the same files."""
import json
import shutil
import subprocess

import pytest

import mlid
from conftest import CLI, source_path


@pytest.fixture(scope="module")
def examples(tmp_path_factory):
    """A copy of examples/aircraft and examples/gap, whose records are flown here."""
    root = tmp_path_factory.mktemp("examples")
    shutil.copytree(source_path("examples", "aircraft"), root / "aircraft")
    shutil.copytree(source_path("examples", "gap"), root / "gap")
    return root


def test_aerodb_as_the_cli(examples):
    folder = examples / "aircraft" / "aerodb"
    for flight in sorted(folder.glob("flight_*.toml")):
        cell = flight.stem.split("_")[1]
        record = mlid.simulate(str(flight))
        record.write_csv(str(folder / f"record_{cell}.csv"))
    cli_csv = str(folder / "cli.csv")
    status = subprocess.run([CLI, "aerodb", str(folder / "manifest.toml"), "--csv", cli_csv,
                             "-q"], capture_output=True, text=True)
    assert status.returncode == 0, status.stderr
    db = mlid.aerodb(str(folder / "manifest.toml"), threads=2)
    assert len(db.cells) == 9
    assert all(c["status"] == "estimated" for c in db.cells), [c["status"] for c in db.cells]
    assert [g["name"] for g in db.grid] and len(db.derivatives) == len(db.cells[0]["values"])
    mine = str(folder / "python.csv")
    db.write_csv(mine)
    with open(mine) as a, open(cli_csv) as b:
        assert a.read() == b.read()
    assert db.set.terms


def test_gap_as_the_cli(examples):
    folder = examples / "gap"
    for seed in (1, 2, 3):
        record = mlid.simulate(str(folder / "airplane_3211.toml"), seed=seed)
        record.write_csv(str(folder / f"airplane_{seed}.csv"))
    cli_json = str(folder / "gap.json")
    status = subprocess.run([CLI, "gap", str(folder / "gap.toml"), "--out", cli_json, "-q"],
                            capture_output=True, text=True)
    assert status.returncode == 0, status.stderr
    s = mlid.gap(str(folder / "gap.toml"))
    assert s.verdict == "derivative"
    with open(cli_json) as f:
        assert json.loads(s.to_json()) == json.load(f)
    assert "derivative" in s.full_report()
