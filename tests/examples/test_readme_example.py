"""The README's usage example runs as written (it is examples/quickstart.py, verbatim), and so does
examples/oracle_check.py (at a small size: its first configuration)."""
import re
import runpy

from tests.helpers.paths import ROOT


def test_readme_example_is_the_quickstart_and_runs(capsys):
    readme = (ROOT / "README.md").read_text()
    section = readme.split("<!-- section: usage -->")[1].split("<!-- /section: usage -->")[0]
    block = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    assert block == (ROOT / "examples" / "quickstart.py").read_text()
    runpy.run_path(str(ROOT / "examples" / "quickstart.py"), run_name="__main__")
    printed = capsys.readouterr().out
    assert printed.startswith("(10, 4)")  # plan shape int32[P=10, J=4]


def test_oracle_check_example_prints_its_table(capsys):
    main = runpy.run_path(str(ROOT / "examples" / "oracle_check.py"))["main"]
    main(["--runs", "16", "--particles", "32", "--limit", "1"])
    rows = [line.split("|")[1:-1] for line in capsys.readouterr().out.splitlines() if line.startswith("| (")]
    assert len(rows) == 1
    tv_smc, tv_decoding, z_error = (float(x) for x in rows[0][-3:])
    assert 0.0 <= tv_smc <= 1.0 and 0.0 <= tv_decoding <= 1.0 and abs(z_error) < 1e3

