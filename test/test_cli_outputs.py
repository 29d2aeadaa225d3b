"""The console tools' shared end (emps_control.cli): outputs into new folders, clear failures."""

import json

from emps_control import plant_report


def test_the_json_goes_into_a_folder_that_did_not_exist(tmp_path, capsys):
    """``--json a/b/f.json`` creates the folders and writes parseable JSON ending in a newline."""
    target = tmp_path / "new" / "deeper" / "plant.json"
    assert plant_report.main(["--json", str(target)]) == 0
    figures = json.loads(target.read_text(encoding="utf-8"))
    assert figures and target.read_text(encoding="utf-8").endswith("\n")


def test_an_unwritable_output_is_one_line_and_exit_code_1(tmp_path, capsys):
    """A folder that cannot be made (a file is in the way) is a message and exit 1, no traceback."""
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    assert plant_report.main(["--json", str(blocker / "plant.json")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("emps_plant_report: cannot write the output:")
    assert "Traceback" not in "\n".join(err)
